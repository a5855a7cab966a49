"""``experiments/formation_bounds.py``: the reference follower laws for the formation residual's goal."""

import json
import sys
from pathlib import Path

import forked
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "docs" / "results" / "formation-bounds" / "formation_bounds.json"
BASE = "tuned PBC (the residual's base)"
ORACLE = "tuned PBC built for the true plant"


@pytest.mark.long
def test_a_tiny_run_writes_every_row_and_starts_its_search_from_the_preset(tmp_path):
    command = [sys.executable, "experiments/formation_bounds.py", "--test-starts", "2", "--tuning-starts", "1"]
    forked.run([*command, "--trials", "2", "--out", str(tmp_path)], cwd=ROOT, check=True)
    results = json.loads((tmp_path / "formation_bounds.json").read_text())
    rows = results["rows"]
    assert set(rows) == {
        BASE,
        "follower gains searched on combined",
        ORACLE,
        "follower law leader-tracking",
        "follower law leader-pose-tracking",
    }
    assert set(rows[ORACLE]) == {"combined"} and all(
        set(rows[name]) == {"nominal", "combined"} for name in rows if name != ORACLE
    )
    assert all("change" not in entry for entry in rows[BASE].values())
    assert all(len(entry["per_start_rmse"]) == 2 for by in rows.values() for entry in by.values())
    assert results["search"]["best_value"] <= results["search"]["preset_value"]
    assert (tmp_path / "formation_bounds.md").read_text().count("\n| ") == len(rows) + 1


def test_the_shipped_table_reproduces_on_two_starts():
    """The base and the model oracle under ``combined`` give the shipped per-start RMSE on test starts 0 and 1."""
    from agents.formation.followers import env_kwargs, formation_scores
    from baselines.pbc_formation import PBCFormation
    from pbc_envs import formation_v0
    from pbc_envs.scenarios import HEAVY_PARAMS

    rows = json.loads(SHIPPED.read_text())["rows"]
    kwargs = env_kwargs("track", "combined")
    base = formation_scores(None, kwargs, [0, 1], "tuned")["per_start_rmse"]
    np.testing.assert_allclose(base, rows[BASE]["combined"]["per_start_rmse"][:2], rtol=1e-6)
    oracle_kwargs = {**kwargs, "nominal_params": HEAVY_PARAMS}
    oracle = PBCFormation.for_env(formation_v0.parallel_env(**oracle_kwargs), gains="tuned")
    scores = formation_scores(oracle, oracle_kwargs, [0, 1], "tuned")["per_start_rmse"]
    np.testing.assert_allclose(scores, rows[ORACLE]["combined"]["per_start_rmse"][:2], rtol=1e-6)
    assert not np.allclose(scores, base)  # the oracle is another law
