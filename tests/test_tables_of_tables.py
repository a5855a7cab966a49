"""The tables made of other tables: the README's headline (agents.protocol.headline) and the traction world's learners
beside the NMPCs (agents.protocol.beside_nmpc) read the generated tables' JSON, re-run nothing, and refuse to put
side by side rows tested on different starts."""

from __future__ import annotations

import copy

import pytest

from agents.protocol import beside_nmpc, headline
from agents.training.arguments import UsageError
from pbc_eval.readme import BLOCKS, ROOT


def test_the_headline_is_what_its_command_writes_from_the_shipped_tables():
    output = next(block.output for block in BLOCKS if block.name == "headline")
    assert headline.headline() == (ROOT / output).read_text()


def test_the_headline_reads_every_row_from_its_table():
    table = headline.headline()
    flagship = headline.comparison_of("residual-sac-guarded")["track"]["scenarios"]["combined"]
    row = flagship["residual-tuned-sac-guarded"]
    iqm = row["iqm_rmse"]
    assert (
        f"{iqm['iqm']:.3f} [{iqm['low']:.3f}, {iqm['high']:.3f}] · Δ {100 * row['change_vs_base']['change']:+.1f} %"
        in table
    )


def test_the_headline_refuses_tables_tested_on_other_starts(monkeypatch):
    real = headline.comparison_of

    def other_starts(block: str) -> dict:
        table = copy.deepcopy(real(block))
        if block == "pure-sac":
            table["settings"]["test_seed"] = 7
        return table

    monkeypatch.setattr(headline, "comparison_of", other_starts)
    with pytest.raises(UsageError, match="different starts"):
        headline.headline()


def _row(per_seed_starts: list[list[float]]) -> dict:
    return {"per_start_rmse": per_seed_starts}


def test_beside_nmpc_averages_the_learner_over_the_nmpc_starts_only():
    comparison = {
        "settings": {"test_seed": 0},
        "track": {
            "scenarios": {
                "nominal": {"residual-tuned-sac-guarded": _row([[1.0, 3.0, 100.0], [2.0, 4.0, 100.0]])},
                "wet": {"residual-tuned-sac-guarded": _row([[1.0, 1.0, 100.0], [3.0, 5.0, 100.0]])},
            }
        },
    }
    controllers = [
        [
            {"task": "track", "scenario": "nominal", "policy": "nmpc", "starts": 2, "rmse": 2.5},
            {"task": "track", "scenario": "wet", "policy": "nmpc", "starts": 2, "rmse": 2.0},
            {"task": "track", "scenario": "wet", "policy": "nmpc-oracle", "starts": 1, "rmse": 1.0},
        ]
    ]
    table = beside_nmpc.beside_nmpc(comparison, controllers)
    # nominal: seeds' means over the first 2 starts 2.0 and 3.0 -> 2.5, worst 3.0, ratio 1.00; no oracle row
    assert "| `nominal` | 2.500 | 2.500 (worst seed 3.000; 1.00×) | – | – |" in table
    # wet: means 1.0 and 4.0 -> 2.5 (1.25× the NMPC); on the oracle's one start: 1.0 and 3.0 -> 2.0, 2.00×
    assert "| `wet` | 2.000 | 2.500 (worst seed 4.000; 1.25×) | 1.000 | 2.000 (worst seed 3.000; 2.00×) |" in table


def test_beside_nmpc_reads_several_comparisons_as_one():
    settings = {"test_seed": 0, "test_starts": 100}
    learners = {"settings": settings, "track": {"scenarios": {"wet": {"pbc-tuned": 1, "pure-sac": 2}}}}
    gated = {"settings": settings, "track": {"scenarios": {"wet": {"pbc-tuned": 1, "gated": 3}}}}
    assert beside_nmpc.merged([learners, gated])["track"]["scenarios"]["wet"] == {
        "pbc-tuned": 1,
        "pure-sac": 2,
        "gated": 3,
    }
    with pytest.raises(UsageError, match=r"rows \['pure-sac'\] are in more than one"):
        beside_nmpc.merged([learners, learners])
    with pytest.raises(UsageError, match="share their test seed and starts"):
        beside_nmpc.merged([learners, {**gated, "settings": {"test_seed": 0, "test_starts": 20}}])


def test_beside_nmpc_refuses_other_test_starts():
    with pytest.raises(UsageError, match="seed 0"):
        beside_nmpc.beside_nmpc({"settings": {"test_seed": 7}}, [])


def test_the_last_models_are_rows_beside_the_selected_ones_against_the_same_base():
    from pathlib import Path

    from agents.protocol.compare import LAST, base_of, table_rows

    runs = {"residual-tuned-sac-guarded": [Path("s0"), Path("s1")], "pure-sac": [Path("p0")]}
    rows = table_rows("track", runs, last=("residual-tuned-sac-guarded",))
    assert rows["residual-tuned-sac-guarded" + LAST] == [("s0/final.zip", False), ("s1/final.zip", False)]
    assert rows["residual-tuned-sac-guarded"] == [("s0/model.zip", False), ("s1/model.zip", False)]
    assert "pure-sac" + LAST not in rows
    assert base_of("residual-tuned-sac-guarded" + LAST) == base_of("residual-tuned-sac-guarded") == "pbc-tuned"


def test_the_traction_worlds_residuals_train_half_their_robots_on_the_nominal_plant():
    from agents.protocol.compare import agent_flags

    for task in ("track", "stabilize"):
        flags = agent_flags("residual-tuned-sac-guarded", task, "randomized-traction")
        assert flags.count("--nominal-share") == 1 and flags[flags.index("--nominal-share") + 1] == "0.5"
        assert "--passivity-guard" in flags
    # the other world and the pure agents keep their own settings
    assert agent_flags("residual-tuned-sac-guarded", "track", "randomized").count("0.25") == 1
    assert "--nominal-share" not in agent_flags("pure-sac", "track", "randomized-traction")
    # the slip-gated residual trains on the slipping world alone: on the nominal plant it is its base
    gated = agent_flags("residual-tuned-sac-guarded-gated", "track", "randomized-traction")
    assert "--nominal-share" not in gated and gated[gated.index("--slip-gate") + 1] == "0.3"

    # the traction world's ungated stabilizing residual acts with a wider residual than the no-slip world's
    def scale(agent: str, scenario: str) -> str:
        flags = agent_flags(agent, "stabilize", scenario)
        return flags[flags.index("--residual-scale") + 1]

    assert scale("residual-tuned-sac-guarded", "randomized-traction") == "0.2"
    assert (
        scale("residual-tuned-sac-guarded", "randomized")
        == scale("residual-tuned-sac-guarded-gated", "randomized-traction")
        == "0.05"
    )


def test_every_agent_row_is_compared_with_its_own_base():
    from agents.protocol.compare import AGENTS, LAST, base_of

    paper_based = {"residual-paper"}
    for agent in AGENTS:
        expected = "pbc" if agent in paper_based else "pbc-tuned"
        assert base_of(agent) == base_of(agent + LAST) == base_of(agent + "+guard") == expected, agent
    assert base_of("pbc-tuned") is None and base_of("kanayama") is None
