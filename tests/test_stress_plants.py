"""``experiments/stress_plants.py``: the shipped SAC residuals on plants that no table names."""

import functools
import importlib.util
import json
import sys
from pathlib import Path

import forked
import pytest

from agents.scoring import scenario_scores
from pbc_envs.scenarios import DAMPING, PAPER_PARAMS, TRAINING_DELAY, TRAINING_RANDOMIZATION, make_env

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "docs" / "results" / "stress-plants" / "stress_plants.json"


@functools.cache
def _script():
    """The script as a module (its dataclass needs it in ``sys.modules``)."""
    spec = importlib.util.spec_from_file_location("stress_plants", ROOT / "experiments" / "stress_plants.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _outside(low: float, high: float, factor: float) -> bool:
    return not low <= factor <= high


@pytest.mark.parametrize("plant", list(_script().PLANTS))
def test_every_plant_lies_outside_the_training_distribution(plant):
    kwargs = _script().PLANTS[plant]
    departures = []
    if "control_delay" in kwargs:
        departures.append(_outside(*TRAINING_DELAY, kwargs["control_delay"]))
    if "params" in kwargs:
        assert kwargs["nominal_params"] == PAPER_PARAMS  # the controllers keep the paper's model
        for name in ("m", "I", "J"):
            factor = getattr(kwargs["params"], name) / getattr(PAPER_PARAMS, name)
            departures.append(_outside(*TRAINING_RANDOMIZATION[name], factor))
    if "damping" in kwargs:
        factors = {d / nominal for d, nominal in zip(kwargs["damping"], DAMPING, strict=True)}
        assert len(factors) == 1
        departures.append(_outside(*TRAINING_RANDOMIZATION["damping"], factors.pop()))
    assert any(departures), plant
    make_env("track", kwargs).close()  # a valid env


@pytest.mark.long
def test_a_tiny_run_writes_every_row_and_refuses_unknown_plants(tmp_path):
    command = [sys.executable, "experiments/stress_plants.py", "--starts", "2", "--plants", "delay-4", "--tasks"]
    forked.run([*command, "track", "--seeds", "0", "--out", str(tmp_path)], cwd=ROOT, check=True)
    results = json.loads((tmp_path / "stress_plants.json").read_text())
    rows = results["track"]["delay-4"]
    script = _script()
    labels = [script.AGENTS[key].label for key in script.Args().agents]  # the default columns
    assert set(rows) == {"pbc-tuned", *labels}
    for column in labels:
        assert len(rows[column]["per_seed_rmse"]) == 1 and len(rows[column]["per_start_rmse"][0]) == 2
        change = rows[column]["change_vs_base"]
        assert change["low"] <= change["change"] <= change["high"]
    assert (tmp_path / "stress_plants.md").read_text().count("| `delay-4` |") == 1
    refused = forked.run([*command, "track", "--plants", "nope"], cwd=ROOT)
    assert refused.returncode != 0 and "--plants must be among" in refused.stderr


def test_the_shipped_base_rows_reproduce():
    results = json.loads(SHIPPED.read_text())
    plants, starts = _script().PLANTS, results["settings"]["starts"]
    for task in results["settings"]["tasks"]:
        for plant in ("delay-4", "light-0.4"):
            scores = scenario_scores("pbc-tuned", task, plants[plant], starts, results["settings"]["starts_seed"])
            assert scores["rmse_position"] == pytest.approx(
                results[task][plant]["pbc-tuned"]["rmse_position"]["mean"], rel=1e-9
            )
