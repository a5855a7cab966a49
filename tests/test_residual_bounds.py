"""``experiments/residual_bounds.py``: the reference laws for the single-robot residual's goal under ``combined``."""

import json
import sys
from pathlib import Path

import forked
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "docs" / "results" / "residual-bounds" / "residual_bounds.json"
ORACLE = "tuned law built for the true plant"
SEARCHED = "gains searched on combined"


@pytest.mark.long
def test_a_tiny_run_writes_every_row_and_starts_its_search_from_the_preset(tmp_path):
    command = [sys.executable, "experiments/residual_bounds.py", "--test-starts", "2", "--tuning-starts", "1"]
    forked.run([*command, "--trials", "2", "--out", str(tmp_path)], cwd=ROOT, check=True)
    results = json.loads((tmp_path / "residual_bounds.json").read_text())
    assert set(results["tasks"]) == {"track", "stabilize"}
    for task, baselines in (("track", "kanayama"), ("stabilize", "polar")):
        bounds = results["tasks"][task]
        rows = bounds["rows"]
        assert set(rows) == {"pbc", "pbc-tuned", baselines, ORACLE, SEARCHED}
        assert set(rows[ORACLE]) == {"combined"}
        assert all(set(rows[name]) == {"nominal", "combined"} for name in rows if name != ORACLE)
        assert all("change" not in entry for entry in rows["pbc-tuned"].values())
        assert all(len(entry["per_start_rmse"]) == 2 for by in rows.values() for entry in by.values())
        # the preset is trial 0, so the search can only improve on it
        assert bounds["search"]["best_value"] <= bounds["search"]["preset_value"]
        assert bounds["goal"] == pytest.approx(0.7 * rows["pbc-tuned"]["combined"]["iqm"]["iqm"])
    table = (tmp_path / "residual_bounds.md").read_text()
    assert table.count("\n| ") == sum(len(b["rows"]) + 1 for b in results["tasks"].values())


@pytest.mark.parametrize("task", ["track", "stabilize"])
def test_the_shipped_table_reproduces_on_two_starts(task):
    """The base and the model oracle under ``combined`` give the shipped per-start RMSE on the first two test
    starts, and the oracle is a law of its own (the true plant's mass, inertias and damping)."""
    from agents.scoring import scenario_scores
    from baselines import PBCStabilizer, PBCTracker
    from pbc_envs.scenarios import DAMPING, HEAVY_PARAMS

    rows = json.loads(SHIPPED.read_text())["tasks"][task]["rows"]
    base = scenario_scores("pbc-tuned", task, "combined", 2, 0)["per_start_rmse"]
    np.testing.assert_allclose(base, rows["pbc-tuned"]["combined"]["per_start_rmse"][:2], rtol=1e-6)
    law = {"track": PBCTracker, "stabilize": PBCStabilizer}[task]

    def oracle(env):
        return law(HEAVY_PARAMS, env.unwrapped.action_limits, law.preset("tuned"), np.asarray(DAMPING))

    scores = scenario_scores(oracle, task, "combined", 2, 0)["per_start_rmse"]
    np.testing.assert_allclose(scores, rows[ORACLE]["combined"]["per_start_rmse"][:2], rtol=1e-6)
    assert not np.allclose(scores, base)
