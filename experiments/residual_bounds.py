"""How far below the tuned PBC can a law of this project take the single robot's RMSE under ``combined``? The
reference rows for the residual's goal there (its base is the tuned PBC).

On the comparison's test starts (:mod:`agents.protocol.compare`: 100 seeded starts of seed 0,
:func:`agents.scoring.scenario_scores`) under ``nominal`` and ``combined``, per task, the position RMSE of:

* the tuned PBC (the residual's base);
* the same law built for the true plant of ``combined`` (its heavy mass and inertias and its damping R₂₂ instead of
  the paper's undamped model: the model oracle; the per-episode ±10 % spread, the delay and the sensor noise stay);
* the tuned law with its gains searched on ``combined`` itself (the gain oracle): Optuna TPE (seed 0, ``trials``
  trials, the tuned preset enqueued first) over the search space of ``experiments/tune_gains.py`` with every gain
  log-uniform in [0.2, ``gain_high``], on ``tuning_starts`` starts of seed 2000 (the gain tuning's, disjoint from
  the test starts), objective the residual's metric: mean position RMSE plus 10 per failed episode;
* the other laws of the task's tables (:data:`agents.protocol.grid.BASELINES`), for reference;

with the mean final heading error and the fraction of saturated steps beside it (the gain oracle's objective is the
position RMSE alone, the tuned presets' also charges the final errors and saturation: ``experiments/tune_gains.py``).

IQM over the starts with its 95 % stratified-bootstrap interval and the change against the tuned PBC under the
same scenario (:mod:`agents.protocol.statistics`, rliable). The residual's goal under ``combined`` is 0.7 × the base's
IQM.

    python experiments/residual_bounds.py                       # about 5 min on one core
    python experiments/residual_bounds.py --test-starts 4 --tuning-starts 2 --trials 2 --out /tmp/bounds

Writes ``<out>/residual_bounds.json`` and ``<out>/residual_bounds.md``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import tune_gains  # the sibling script (a script's folder is on its path): its search space and objectives
import tyro

from agents.protocol import statistics
from agents.protocol.grid import BASELINES
from baselines import PBCStabilizer, PBCTracker, StabilizerGains, TrackerGains
from pbc_envs.scenarios import DAMPING, HEAVY_PARAMS, scenario_kwargs
from pbc_eval.files import atomic_write_text
from pbc_eval.harness import evaluate_batch, scenario_set

TASKS = ("track", "stabilize")
SCENARIOS = ("nominal", "combined")
#: The row every other one is compared with.
BASE_ROW = "pbc-tuned"
#: The residual's goal under ``combined``: this fraction of its base's IQM RMSE.
GOAL_FRACTION = 0.7
LAWS = {"track": PBCTracker, "stabilize": PBCStabilizer}
SEARCH_SPACES = {"track": tune_gains.suggest_tracker_gains, "stabilize": tune_gains.suggest_stabilizer_gains}


@dataclass
class Args:
    """Arguments of ``experiments/residual_bounds.py``."""

    tasks: tuple[str, ...] = TASKS
    """tasks to bound"""
    test_starts: int = 100
    """test starts (the comparison's: seed 0)"""
    tuning_starts: int = 12
    """starts of the gain search (seed 2000, as the gain tuning)"""
    trials: int = 200
    """Optuna trials of each gain search (about 0.1 s each: the tuned presets had 120 and 400)"""
    gain_high: float = 1000.0
    """upper end of every searched gain (the tuned tracker preset lies near the tuning's 100)"""
    out: Path = Path("results/residual-bounds")
    """where the JSON and the table go"""


def preset_trial(task: str) -> dict[str, float]:
    """The tuned preset as an Optuna trial of ``experiments/tune_gains.py``'s search space."""
    gains = LAWS[task].preset("tuned")
    if isinstance(gains, TrackerGains):
        return {"position_weight": gains.position_weight, "heading_weight": gains.heading_weight,
                "c_v": gains.damping_gain[0], "c_omega": gains.damping_gain[1]}  # fmt: skip
    k_x, k_y, k_theta = gains.potential_weights
    return {"gamma_amplitude": gains.gamma_amplitude, "k_x": k_x, "k_y": k_y, "k_theta": k_theta,
            "c_v": gains.damping_gain[0], "c_omega": gains.damping_gain[1]}  # fmt: skip


def search_gains(task: str, args: Args) -> tuple[TrackerGains | StabilizerGains, optuna.Study]:
    """The gain oracle of ``task``: its law's gains searched under ``combined`` (module docstring)."""
    starts = scenario_set(task, args.tuning_starts, seed=tune_gains.SELECTION_SEED, include_paper=False)
    seeds, env_kwargs = [s.seed for s in starts], scenario_kwargs(task, "combined")

    def objective(trial: optuna.Trial) -> float:
        gains = SEARCH_SPACES[task](trial, args.gain_high)
        metrics = evaluate_batch(lambda env: LAWS[task].for_env(env, gains), task, seeds, env_kwargs)
        return float(metrics["rmse_position"].mean() + 10.0 * metrics["failed"].sum())

    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=0))
    study.enqueue_trial(preset_trial(task))
    study.optimize(objective, n_trials=args.trials)
    gains_class = TrackerGains if task == "track" else StabilizerGains
    best = study.best_trial.user_attrs["gains"]
    return gains_class(**{k: tuple(v) if isinstance(v, list) else v for k, v in best.items()}), study


def model_oracle(task: str) -> Any:
    """The tuned law built for the true plant of ``combined``: a factory env -> policy."""
    law = LAWS[task]
    return lambda env: law(HEAVY_PARAMS, env.unwrapped.action_limits, law.preset("tuned"), np.asarray(DAMPING))


def bound_task(task: str, args: Args) -> dict[str, Any]:
    """Every row of one task (module docstring), with the gain search's record."""
    started = time.perf_counter()
    gains, study = search_gains(task, args)
    search_seconds = time.perf_counter() - started

    def searched(env: Any) -> Any:
        return LAWS[task].for_env(env, gains)

    candidates: dict[str, Any] = {name: name for name in BASELINES[task]}
    candidates["tuned law built for the true plant"] = model_oracle(task)
    candidates["gains searched on combined"] = searched
    # the comparison's test starts (agents.scoring.scenario_scores): seed 0, no paper start
    test_seeds = [s.seed for s in scenario_set(task, args.test_starts, seed=0, include_paper=False)]
    rows: dict[str, dict[str, Any]] = {}
    for name, policy in candidates.items():
        for scenario in SCENARIOS:
            if name == "tuned law built for the true plant" and scenario == "nominal":
                continue  # the nominal plant is the paper's: the oracle is the base there
            metrics = evaluate_batch(policy, task, test_seeds, scenario_kwargs(task, scenario))
            rows.setdefault(name, {})[scenario] = {
                "per_start_rmse": [float(v) for v in metrics["rmse_position"]],
                "failures": int(metrics["failed"].sum()),
                "iqm": statistics.iqm_interval([metrics["rmse_position"]]),
                # what a position-only objective may trade: the heading at the end, saturated inputs
                "final_heading_error": float(metrics["final_heading_error"].mean()),
                "saturation_fraction": float(metrics["saturation_fraction"].mean()),
            }
    for name, by_scenario in rows.items():
        for scenario, entry in by_scenario.items():
            if name != BASE_ROW:
                entry["change"] = statistics.change_interval(
                    [entry["per_start_rmse"]], [rows[BASE_ROW][scenario]["per_start_rmse"]]
                )
    return {
        "rows": rows,
        "goal": GOAL_FRACTION * rows[BASE_ROW]["combined"]["iqm"]["iqm"],
        "search": {
            "best_gains": asdict(gains),
            "best_value": study.best_value,
            "preset_value": study.trials[0].value,
            "wall_s": round(search_seconds, 1),
        },
    }


def main() -> None:
    args = tyro.cli(Args)
    # seeding: every start is a seeded reset (test seed 0, tuning seed 2000); the sampler and the bootstrap seed 0
    args.out.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    started = time.perf_counter()
    results = {
        "args": {**asdict(args), "out": str(args.out)},
        "tasks": {task: bound_task(task, args) for task in args.tasks},
    }
    results["wall_s"] = round(time.perf_counter() - started, 1)
    atomic_write_text(args.out / "residual_bounds.json", json.dumps(results, indent=2) + "\n")
    atomic_write_text(args.out / "residual_bounds.md", markdown(results))
    print(markdown(results))


def heading_and_saturation(entry: dict[str, Any]) -> str:
    """A cell's note: the mean final heading error and the saturated fraction."""
    return f"{entry['final_heading_error']:.2f} rad, {100 * entry['saturation_fraction']:.0f} %"


def markdown(results: dict[str, Any]) -> str:
    """The table of ``residual_bounds.md``."""
    args = results["args"]
    lines = [
        f"Single robot, position RMSE (m) from {args['test_starts']} test starts: IQM [95 % CI] (rliable) and the "
        f"change against the tuned PBC under the same scenario. Gain search: {args['trials']} TPE trials on "
        f"{args['tuning_starts']} starts of seed {tune_gains.SELECTION_SEED} under `combined`, gains in [0.2, "
        f"{args['gain_high']:g}], objective the mean position RMSE (+ 10 per failure). After the semicolon: the mean "
        "final heading error and the fraction of steps with a saturated input, which a position-only objective may "
        f"trade. Goal: the residual's IQM under `combined` ≤ {GOAL_FRACTION} × the base's.",
    ]
    for task, bounds in results["tasks"].items():
        search = bounds["search"]
        lines += [
            "",
            f"**{task}** (goal under `combined`: {bounds['goal']:.3f} m; gain search {search['wall_s']:.0f} s, best "
            f"objective {search['best_value']:.4f} against the tuned preset's {search['preset_value']:.4f})",
            "",
        ]
        lines += statistics.interval_table(bounds["rows"], SCENARIOS, "law", heading_and_saturation)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
