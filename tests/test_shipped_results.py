"""The residual-RL, pure-SAC and residual-SAC tables of the README are the output of ``agents.protocol.compare`` on the
shipped agents."""

import json
from pathlib import Path

import numpy as np
import pytest

from agents.protocol.compare import LAST, Args, markdown, readme_block
from agents.protocol.grid import run_dir
from agents.registry import load_agent
from agents.scoring import scenario_scores
from pbc_eval.readme import block_content, page_of

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
SHIPPED = ROOT / "docs" / "results" / "residual"


#: generated table (docs/results/<block>) -> the agent whose seed-0 model is re-tested, under which scenario, on which
#: tasks
REPRODUCED = {
    "residual": ("residual-tuned", "combined", ("track", "stabilize")),
    "pure-sac": ("pure-sac", "nominal", ("track", "stabilize")),
    "residual-sac": ("residual-tuned-sac", "combined", ("track", "stabilize")),
    "residual-sac-guarded": ("residual-tuned-sac-guarded", "combined", ("track", "stabilize")),
    "traction-gated": ("residual-tuned-sac-guarded-gated", "ice", ("track",)),  # a sensed agent, slip-gated
}


def shipped_table(folder: str = "residual") -> dict:
    return json.loads((ROOT / "docs" / "results" / folder / "comparison.json").read_text())


def test_the_docs_block_is_the_comparison_table():
    block = block_content(page_of(readme_block()).read_text(), readme_block())
    assert block.strip() == (SHIPPED / "comparison.md").read_text().strip()
    results = shipped_table()
    assert markdown(results, Args(tasks=("track", "stabilize"))).strip() == block.strip()


@pytest.mark.parametrize(
    ("folder", "task"), [(folder, task) for folder, (*_, tasks) in REPRODUCED.items() for task in tasks]
)
@pytest.mark.long
def test_a_shipped_agent_reproduces_its_table_entry(task, folder):
    results = shipped_table(folder)
    agent_name, scenario, _ = REPRODUCED[folder]
    starts, seed = results["settings"]["test_starts"], results["settings"]["test_seed"]
    trained_on = results["settings"]["training_scenario"]
    agent = load_agent(run_dir(MODELS, task, agent_name, 0, trained_on) / "model.zip")  # models/<task>/<name>/s0
    row = results[task]["scenarios"][scenario][agent_name]
    scores = scenario_scores(agent, task, scenario, starts, seed)
    assert scores["rmse_position"] == pytest.approx(row["per_seed_rmse"][0], rel=1e-9)
    assert scores["per_start_rmse"] == pytest.approx(row["per_start_rmse"][0], abs=1e-6)
    base = results[task]["scenarios"][scenario]["pbc-tuned"]["rmse_position"]["mean"]
    assert scenario_scores("pbc-tuned", task, scenario, starts, seed)["rmse_position"] == pytest.approx(base, rel=1e-9)


@pytest.mark.parametrize("folder", list(REPRODUCED))
def test_every_table_row_has_its_rliable_statistics(folder):
    results = shipped_table(folder)
    assert set(REPRODUCED[folder][2]) <= set(results)
    for task in REPRODUCED[folder][2]:
        for scenario, rows in results[task]["scenarios"].items():
            for name, row in rows.items():
                iqm = row["iqm_rmse"]
                assert iqm["low"] <= iqm["iqm"] <= iqm["high"], (task, scenario, name)
                if name.startswith(("residual", "pure")):
                    agent = name.removesuffix(LAST).removesuffix("+guard")  # a last model's row: its agent's runs
                    runs = len(results[task]["training"][agent]["timesteps"])
                    assert runs == len(results["settings"]["seeds"]) >= 3, (task, name)
                    assert len(row["per_start_rmse"]) == runs and len(row["per_start_rmse"][0]) == 100
                    change = row["change_vs_base"]
                    assert change["low"] <= change["change"] <= change["high"]
                    assert 0.0 <= row["improvement_probability"]["p"] <= 1.0


@pytest.mark.parametrize("task", ["track", "stabilize"])
def test_shipped_guarded_agents_never_inject_energy_into_the_storage(task):
    """``residual-tuned-sac-guarded`` carries its guard: along a rollout under ``combined`` every executed action
    differs from the PBC's by a Δa whose component along g = L ⊙ ȳ is ≤ 0 up to the float32 rounding of the actions
    (ȳᵀΔu = gᵀΔa ≤ 0), and the residual is not idle."""
    from agents.residual.guard import base_terms
    from pbc_envs.scenarios import make_env

    agent = load_agent(MODELS / task / "residual-sac-guarded" / "s0" / "model.zip")
    assert agent.passivity_guard
    env = make_env(task, "combined")
    observation, _ = env.reset(seed=0)
    state, along, changes = None, [], []
    for _ in range(400):
        action, state = agent.predict(observation, state)
        base, output = base_terms(agent.base_policy, observation, True)
        delta = action.astype(np.float64) - base
        g = np.asarray(agent.base_policy.action_limits) * output
        changes.append(float(np.linalg.norm(delta)))
        if np.linalg.norm(g) > 0:
            along.append(float(g @ delta) / float(np.linalg.norm(g)))
        observation, _, terminated, truncated, _ = env.step(action)
        assert not (terminated or truncated)
    env.close()
    assert len(along) > 300 and max(along) <= 1e-6  # actions in [-1, 1] round to float32 within 6e-8
    assert np.median(changes) > 1e-3  # the learner does act
