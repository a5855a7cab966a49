"""Tune the NMPC's horizon and weights (``baselines.nmpc``) with Optuna, as ``tune_gains.py`` tunes the PBC presets.

Objective: the mean position RMSE of the nominal-model NMPC over ``starts`` selection starts (seed 1000, the
selection seed of the comparison; disjoint from the test starts of seeds 0 and 7) of the nominal plant, 60 s at
dt = 0.05, plus 10 m per failed episode. A trial whose median solve takes longer than ``max_solve_ms`` is pruned, so
the preset stays real-time on this machine. TPE (seeded), the PBC presets' library and protocol.

    python experiments/tune_nmpc.py --tasks track --trials 16 --starts 3      # about 10 min on one core

Writes ``baselines/nmpc_presets.json`` (``--out``): per task, the best weights and horizon, the objective, the
defaults' objective and the search.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import optuna
import tyro

from baselines.nmpc import NMPC, PRESETS_FILE, NMPCWeights
from pbc_eval.files import atomic_write_text
from pbc_eval.harness import evaluate_batch, scenario_set

SELECTION_SEED = 1000
FAILURE_PENALTY = 10.0


@dataclass
class Args:
    """Arguments of ``experiments/tune_nmpc.py``."""

    tasks: tuple[str, ...] = ("track", "stabilize")
    """tasks to tune"""
    trials: int = 16
    """Optuna trials per task"""
    starts: int = 3
    """selection starts per trial (seed 1000)"""
    seconds: float = 60.0
    """episode length (s)"""
    max_solve_ms: float = 25.0
    """prune a trial whose median solve is slower (ms)"""
    seed: int = 0
    """sampler seed"""
    out: Path = PRESETS_FILE
    """the presets file to write"""


def objective_of(task: str, weights: NMPCWeights, horizon: int, args: Args) -> tuple[float, dict]:
    seeds = [s.seed for s in scenario_set(task, args.starts, seed=SELECTION_SEED, include_paper=False)]
    controllers: list[NMPC] = []

    def factory(env):
        controllers.append(NMPC.for_env(env, model="nominal", horizon=horizon, weights=weights))
        return controllers[-1]

    metrics = evaluate_batch(factory, task, seeds, {"episode_seconds": args.seconds})
    value = float(np.mean(metrics["rmse_position"]) + FAILURE_PENALTY * np.mean(metrics["failed"]))
    return value, controllers[0].statistics.summary(0.05)


def tune(task: str, args: Args) -> dict:
    start = time.perf_counter()
    default, default_timing = objective_of(task, NMPCWeights(), 20, args)

    def objective(trial: optuna.Trial) -> float:
        weights = NMPCWeights(
            heading=trial.suggest_float("heading", 0.05, 5.0, log=True),
            velocity=trial.suggest_float("velocity", 1e-3, 2.0, log=True) if task == "track" else 0.0,
            effort=trial.suggest_float("effort", 1e-4, 0.1, log=True),
            smoothness=trial.suggest_float("smoothness", 1e-3, 1.0, log=True),
            terminal=trial.suggest_float("terminal", 0.5, 50.0, log=True),
        )
        horizon = trial.suggest_int("horizon", 8, 30, step=2)
        value, timing = objective_of(task, weights, horizon, args)
        trial.set_user_attr("timing", timing)
        if timing["solve_ms_median"] > args.max_solve_ms:
            raise optuna.TrialPruned(f"median solve {timing['solve_ms_median']:.1f} ms")
        return value

    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=args.seed))
    study.enqueue_trial({"heading": 0.5, "velocity": 0.01, "effort": 0.01, "smoothness": 0.05, "terminal": 5.0,
                         "horizon": 20})  # fmt: skip
    study.optimize(objective, n_trials=args.trials, show_progress_bar=True)
    best = study.best_trial
    weights = {name: best.params.get(name, 0.0) for name in ("heading", "velocity", "effort", "smoothness", "terminal")}
    return {
        "weights": {name: round(value, 5) for name, value in weights.items()},
        "horizon": int(best.params["horizon"]),
        "objective": round(best.value, 5),
        "default_objective": round(default, 5),
        "timing": best.user_attrs["timing"],
        "default_timing": default_timing,
        "search": {
            "command": f"python experiments/tune_nmpc.py --tasks {task} --trials {args.trials} --starts {args.starts}",
            "library": f"optuna {optuna.__version__}",
            "sampler": f"TPESampler(seed={args.seed})",
            "selection_seed": SELECTION_SEED,
            "selection_starts": args.starts,
            "trials": args.trials,
            "pruned_slower_than_ms": args.max_solve_ms,
            "wall_time_s": round(time.perf_counter() - start, 1),
        },
    }


def main(args: Args) -> None:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    presets = json.loads(args.out.read_text()) if args.out.exists() else {}
    for task in args.tasks:
        presets[task] = tune(task, args)
        atomic_write_text(args.out, json.dumps(presets, indent=1) + "\n")
        print(task, json.dumps(presets[task], indent=1))


if __name__ == "__main__":
    main(tyro.cli(Args))
