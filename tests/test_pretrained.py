"""The shipped agents by name (:mod:`agents.pretrained`): the index lists every folder of ``models/`` once and is
what ``python -m agents.pretrained --write-index`` writes; every agent loads and acts; a table entry reproduces
through ``pbc-eval --policy pretrained:...``."""

import csv
from pathlib import Path

import numpy as np
import pytest
import tomllib
from test_shipped_results import REPRODUCED, shipped_table

from agents import pretrained
from agents.formation.followers import env_kwargs, scripted_formation_env
from agents.protocol.grid import run_dir
from pbc_envs.scenarios import make_env
from pbc_envs.wrappers import SensedObservation
from pbc_eval.models import load_named_policy, register_name_resolver

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
ENTRIES = pretrained.available()


def test_the_index_is_what_the_command_writes():
    assert (MODELS / pretrained.INDEX_NAME).read_text() == pretrained.index_text(MODELS)


def test_the_index_lists_every_shipped_folder_once():
    folders = [
        (task.name, agent.name)
        for task in sorted(MODELS.iterdir())
        if task.is_dir() and task.name not in pretrained.NOT_AGENTS
        for agent in sorted(task.iterdir())
        if agent.is_dir()
    ]
    listed = [(entry.task, entry.agent) for entry in ENTRIES]
    assert sorted(listed) == folders and len(set(listed)) == len(listed)
    for entry in ENTRIES:
        seeds = sorted(int(p.name[1:]) for p in (MODELS / entry.task / entry.agent).iterdir())
        assert list(entry.seeds) == seeds and seeds
        for seed in entry.seeds:
            assert (pretrained.path(entry.task, entry.agent, seed) / entry.file).is_file()
        assert all(table.block for table in entry.tables) and entry.env_id


def _observations(task: str, sensors=None) -> np.ndarray:
    """Observations of the agent's env: a sensed agent's carry its sensors' readings (pbc_envs.wrappers)."""
    if task.startswith("formation-"):
        env, _ = scripted_formation_env("tuned", **env_kwargs(task.removeprefix("formation-"), "nominal"))
        observations, _ = env.reset(seed=0)
        return np.stack([observations[name] for name in observations if name != "leader"])
    env = make_env(task, "nominal") if sensors is None else SensedObservation(make_env(task, "nominal"), sensors)
    return np.stack([env.reset(seed=seed)[0] for seed in range(2)])


@pytest.mark.parametrize("entry", ENTRIES, ids=[f"{e.task}/{e.agent}" for e in ENTRIES])
def test_every_shipped_agent_loads_and_acts(entry):
    for seed in entry.seeds:
        agent = pretrained.load(entry.task, entry.agent, seed)
        batch = _observations(entry.task, getattr(agent, "sensors", None))
        actions = agent.predict(batch, deterministic=True)[0]
        assert actions.shape[0] == len(batch) and np.all(np.isfinite(actions)), seed


def test_unknown_names_raise_with_the_allowed_values():
    with pytest.raises(ValueError, match="tasks: .*stabilize.*track"):
        pretrained.load("park", "residual-sac-guarded")
    with pytest.raises(ValueError, match="agents: .*residual-sac-guarded"):
        pretrained.path("track", "residual-sac-guardd", 0)
    with pytest.raises(ValueError, match="seeds: 0, 1, 2, 3, 4"):
        pretrained.load("track", "residual-sac-guarded", seed=9)
    with pytest.raises(ValueError, match="pretrained:<task>/<agent>/<seed>"):
        pretrained.named_policy("track/residual-sac-guarded")


def test_the_protocol_finds_the_shipped_agents_through_the_index():
    assert run_dir(MODELS, "track", "residual-tuned-sac-guarded", 1) == MODELS / "track" / "residual-sac-guarded" / "s1"
    assert not (run_dir(MODELS, "track", "residual-paper", 0) / "model.zip").exists()  # not shipped
    assert run_dir(Path("runs"), "track", "pure", 2) == Path("runs") / "track-randomized-pure-s2"


def test_pbc_eval_resolves_the_pretrained_names_by_entry_point():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["entry-points"]["pbc_eval.policy_names"] == {"pretrained": "agents.pretrained:named_policy"}
    register_name_resolver("pretrained", pretrained.named_policy)  # what the entry point does in an installed copy
    named = load_named_policy("pretrained:stabilize/pure-sac/1")
    assert named.task == "stabilize" and named.name == "pure-sac-s1"
    assert load_named_policy("sac:runs/model.zip") is None  # ALGO:PATH is left to the saved-model loader


def test_pbc_eval_refuses_a_pretrained_agent_of_another_task(tmp_path, capsys):
    from pbc_eval import cli

    register_name_resolver("pretrained", pretrained.named_policy)
    status = cli.main(["--task", "stabilize", "--policy", "pretrained:track/residual-sac-guarded/0", "--no-figures",
                       "--no-progress", "--out", str(tmp_path)])  # fmt: skip
    assert status == 2 and "trained on track, not on stabilize" in capsys.readouterr().err


@pytest.mark.long
def test_pbc_eval_on_a_pretrained_name_reproduces_its_table_entry(tmp_path):
    """``pbc-eval --policy pretrained:track/residual-sac-guarded/0``: its seeded starts are the table's test starts
    (seed 0), so the RMSE of the first one is the table's seed-0 entry."""
    from pbc_eval import cli

    register_name_resolver("pretrained", pretrained.named_policy)
    block = "residual-sac-guarded"
    agent, scenario, _ = REPRODUCED[block]
    entry = pretrained.entry("track", "residual-sac-guarded")
    assert pretrained.TableEntry(block, agent) in entry.tables and entry.protocol_agent == agent
    results = shipped_table(block)
    assert results["settings"]["test_seed"] == 0
    name = "pretrained:track/residual-sac-guarded/0"
    status = cli.main(["--task", "track", "--policy", name, "--condition", scenario, "--episodes", "1",
                       "--no-figures", "--no-progress", "--out", str(tmp_path)])  # fmt: skip
    assert status == 0
    with (tmp_path / "episodes.csv").open() as handle:
        (start,) = [row for row in csv.DictReader(handle) if row["scenario"] == "random-0"]
    assert start["policy"] == "residual-sac-guarded-s0"
    row = results["track"]["scenarios"][scenario][agent]
    assert float(start["rmse_position"]) == pytest.approx(row["per_start_rmse"][0][0], abs=1e-6)


def test_the_demo_names_shipped_agents():
    """``make demo`` (pbc_eval.demo) evaluates pretrained agents by name: every name is in the index."""
    from pbc_eval.demo import POLICIES

    shipped = {(entry.task, entry.agent, seed) for entry in pretrained.available() for seed in entry.seeds}
    named = [p.removeprefix("pretrained:").split("/") for ps in POLICIES.values() for p in ps if "pretrained:" in p]
    assert named and all((task, agent, int(seed)) in shipped for task, agent, seed in named)
