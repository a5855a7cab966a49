"""Tune the PBC gains with Optuna and write the ``"tuned"`` presets (``baselines/presets.json``).

One study per law, TPE sampler with a fixed seed, on *selection* starts drawn from their own seed
(:data:`SELECTION_SEED`), disjoint from the test starts of ``pbc-eval`` (seed 0) and from the training-time
evaluation starts of ``pbc-train``. Every candidate is a valid Theorem 1 law (K > 0, C ≻ 0), so the storage
function stays non-increasing in continuous time whatever the search picks; the objective only ranks them:

* tracker: mean position RMSE over 60 s (m) of the nominal plant;
* stabilizer: mean position RMSE plus mean final position error (m) plus mean final heading error (rad): a
  pose has a heading, and a position-only objective picked a law that parks about 1 rad off;
* formation_stabilizer (the followers' law in stabilize mode, the leader on the tuned stabilizer): the
  followers' mean formation-error RMSE plus mean final formation error (m); the tracking followers run the
  tracker's loop on a shifted reference and use the tracker preset;

plus 10 per failed episode and 10 per unit of saturated-step fraction above 1 %.

    python experiments/tune_gains.py --trials 150            # all laws, about 10 min on 2 cores
    python experiments/tune_gains.py --laws tracker --trials 20
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import optuna
import tyro

from baselines import PBCFormation, PBCStabilizer, PBCTracker, StabilizerGains, TrackerGains
from baselines.policy import PRESETS_FILE
from pbc_envs import formation_v0
from pbc_eval.files import atomic_write_text
from pbc_eval.harness import evaluate_batch, scenario_set

#: Seed of the selection starts (the test starts of ``pbc-eval`` use seed 0, ``pbc-train``'s evaluations 1000).
SELECTION_SEED = 2000
Law = Literal["tracker", "stabilizer", "formation_stabilizer"]


@dataclass
class Args:
    """Arguments of ``experiments/tune_gains.py``."""

    laws: tuple[Law, ...] = ("tracker", "stabilizer", "formation_stabilizer")
    """which presets to search"""
    trials: int = 150
    """Optuna trials per law"""
    starts: int = 12
    """selection starts per trial (seeded random starts of the task's env)"""
    seed: int = 0
    """seed of the TPE sampler"""
    out: Path = PRESETS_FILE
    """presets file to update (only the searched laws are replaced)"""
    storage: Path = Path("results/tune_gains/optuna.db")
    """SQLite file of the studies: a killed search resumes there (finished trials kept; the study continues to
    ``--trials``); delete it to search afresh"""


def _gain(trial: optuna.Trial, name: str, low: float = 0.2, high: float = 100.0) -> float:
    return round(trial.suggest_float(name, low, high, log=True), 3)


def _score(metrics: dict[str, np.ndarray], with_final: bool, with_heading: bool = False) -> float:
    error = metrics["rmse_position"].mean() + (metrics["final_position_error"].mean() if with_final else 0.0)
    if with_heading:
        error += metrics["final_heading_error"].mean()
    saturation = float(np.mean(metrics["saturation_fraction"]))
    return float(error + 10.0 * metrics["failed"].sum() + 10.0 * max(0.0, saturation - 0.01))


def suggest_tracker_gains(trial: optuna.Trial, high: float = 100.0) -> TrackerGains:
    """The tracker's search space (K, C in [0.2, ``high``]), recorded on the trial."""
    gains = TrackerGains(
        position_weight=_gain(trial, "position_weight", high=high),
        heading_weight=_gain(trial, "heading_weight", high=high),
        damping_gain=(_gain(trial, "c_v", high=high), _gain(trial, "c_omega", high=high)),
    )
    trial.set_user_attr("gains", dataclasses.asdict(gains))
    return gains


def tracker_objective(trial: optuna.Trial, seeds: list[int]) -> float:
    gains = suggest_tracker_gains(trial)
    return _score(evaluate_batch(lambda env: PBCTracker.for_env(env, gains), "track", seeds), with_final=False)


def suggest_stabilizer_gains(trial: optuna.Trial, high: float = 100.0) -> StabilizerGains:
    """The stabilizer's search space (k_γ; K, C in [0.2, ``high``]; w stays the env's phase frequency), recorded on
    the trial."""
    gains = StabilizerGains(
        gamma_amplitude=_gain(trial, "gamma_amplitude", 0.1, 30.0),
        potential_weights=(
            _gain(trial, "k_x", high=high),
            _gain(trial, "k_y", high=high),
            _gain(trial, "k_theta", high=high),
        ),
        damping_gain=(_gain(trial, "c_v", high=high), _gain(trial, "c_omega", high=high)),
    )
    trial.set_user_attr("gains", dataclasses.asdict(gains))
    return gains


def stabilizer_objective(trial: optuna.Trial, seeds: list[int]) -> float:
    gains = suggest_stabilizer_gains(trial)
    metrics = evaluate_batch(lambda env: PBCStabilizer.for_env(env, gains), "stabilize", seeds)
    return _score(metrics, with_final=True, with_heading=True)


def formation_rollout(follower_gains: StabilizerGains, seeds: list[int]) -> dict[str, np.ndarray]:
    """The formation (stabilize mode, leader on the tuned stabilizer) from each seeded start, one 60 s episode:
    per start the followers' mean formation-error RMSE and mean final error, and whether the episode failed."""
    env = formation_v0.parallel_env(mode="stabilize")
    policy = PBCFormation.for_env(env, stabilizer_gains=PBCStabilizer.preset("tuned"), follower_gains=follower_gains)
    rmse, final, failed = [], [], []
    for seed in seeds:
        observations, _ = env.reset(seed=seed)
        errors, terminated = [env.formation_errors()], False
        while env.agents:
            observations, _, terminations, _, _ = env.step(policy.act(observations))
            errors.append(env.formation_errors())
            terminated = terminated or any(terminations.values())
        errors = np.asarray(errors)
        rmse.append(np.sqrt(np.mean(errors**2, axis=0)).mean())
        final.append(errors[-1].mean())
        failed.append(terminated)
    return {
        "rmse_position": np.array(rmse),
        "final_position_error": np.array(final),
        "failed": np.array(failed),
        "saturation_fraction": np.zeros(len(seeds)),
    }


def formation_objective(trial: optuna.Trial, seeds: list[int]) -> float:
    gains = suggest_stabilizer_gains(trial)
    return _score(formation_rollout(gains, seeds), with_final=True)


#: law -> (the task whose seeded starts it is selected on, objective)
OBJECTIVES = {
    "tracker": ("track", tracker_objective),
    "stabilizer": ("stabilize", stabilizer_objective),
    "formation_stabilizer": ("stabilize", formation_objective),
}


def tune(law: Law, args: Args) -> dict:
    task, objective = OBJECTIVES[law]
    seeds = [s.seed for s in scenario_set(task, args.starts, seed=SELECTION_SEED, include_paper=False)]
    test_seeds = {s.seed for s in scenario_set(task, 100, seed=0)}
    assert not test_seeds & set(seeds), "selection starts overlap the test starts"
    sampler = optuna.samplers.TPESampler(seed=args.seed)
    args.storage.parent.mkdir(parents=True, exist_ok=True)
    name = f"pbc-{law}-seed{args.seed}-starts{args.starts}"
    study = optuna.create_study(
        direction="minimize", sampler=sampler, study_name=name, storage=f"sqlite:///{args.storage}", load_if_exists=True
    )
    if not study.trials:
        study.enqueue_trial(_paper_trial(law))  # the paper's gains are trial 0: the tuned preset is never worse
    for trial in study.trials:  # a trial that was running when the search was killed runs again
        if trial.state == optuna.trial.TrialState.RUNNING:
            study.enqueue_trial(trial.params, skip_if_exists=False)
    finished = sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    start = time.perf_counter()
    study.optimize(
        lambda trial: objective(trial, seeds), n_trials=max(0, args.trials - finished), show_progress_bar=True
    )
    best = study.best_trial
    return {
        "gains": best.user_attrs["gains"],
        "objective": round(best.value, 5),
        "paper_objective": round(study.trials[0].value, 5),
        "search": {
            "library": f"optuna {optuna.__version__}",
            "sampler": f"TPESampler(seed={args.seed})",
            "trials": args.trials,
            "selection_starts": args.starts,
            "selection_seed": SELECTION_SEED,
            "wall_time_s": round(time.perf_counter() - start, 1),
            "command": f"python experiments/tune_gains.py --laws {law} --trials {args.trials} --starts {args.starts}",
        },
    }


def _paper_trial(law: Law) -> dict[str, float]:
    if law == "tracker":
        return {"position_weight": 1.0, "heading_weight": 1.0, "c_v": 1.0, "c_omega": 5.0}
    return {"gamma_amplitude": 1.0, "k_x": 1.0, "k_y": 1.0, "k_theta": 1.0, "c_v": 1.0, "c_omega": 5.0}


def main() -> None:
    args = tyro.cli(Args)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    presets = json.loads(args.out.read_text()) if args.out.exists() else {}
    for law in args.laws:
        presets[law] = tune(law, args)
        print(law, json.dumps(presets[law], indent=1))
        atomic_write_text(args.out, json.dumps(presets, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
