"""The residual-RL tables of the README are the output of ``agents.compare`` on the shipped agents."""

import json
from pathlib import Path

import pytest

from agents.compare import Args, markdown, readme_block, run_name, scenario_scores
from agents.residual import load_agent
from pbc_eval.readme import block_content

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "residual"


def _results() -> dict:
    return json.loads((SHIPPED / "comparison.json").read_text())


def test_readme_block_is_the_comparison_table():
    block = block_content((ROOT / "README.md").read_text(), readme_block())
    assert block.strip() == (SHIPPED / "comparison.md").read_text().strip()
    results = _results()
    assert markdown(results, Args(tasks=("track", "stabilize"))).strip() == block.strip()


@pytest.mark.parametrize("task", ["track", "stabilize"])
def test_a_shipped_agent_reproduces_its_table_entry(task):
    results = _results()
    args = Args(test_starts=results["settings"]["test_starts"], test_seed=results["settings"]["test_seed"])
    agent = load_agent(SHIPPED / run_name(task, "residual-tuned", 0) / "model.zip")
    row = results[task]["scenarios"]["combined"]["residual-tuned"]
    assert scenario_scores(agent, task, "combined", args)["rmse_position"] == pytest.approx(
        row["per_seed_rmse"][0], rel=1e-9
    )
    base = results[task]["scenarios"]["combined"]["pbc-tuned"]["rmse_position"]
    assert scenario_scores("pbc-tuned", task, "combined", args)["rmse_position"] == pytest.approx(base, rel=1e-9)
