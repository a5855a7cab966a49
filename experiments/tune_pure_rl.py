"""Tune the pure-RL baselines (PPO or SAC on the whole action) with Optuna, so the comparison's pure agents get the
same care as the residual one.

One study per task, TPE sampler with a fixed seed, persisted in an SQLite file (``<out>/optuna.db``): a killed
search resumes where it stopped (finished trials are kept, the study continues to ``--trials``). Every trial is
one ``pbc-train`` run (:func:`agents.training.pbc_train.train`) on the comparison's training scenario
(``randomized``) from the comparison's fixed settings (64 native vector robots, VecNormalize) with the sampled
hyperparameters, for ``--timesteps`` env steps. Its score is the lowest periodic evaluation RMSE (m) on the *tuning*
starts (seed :data:`TUNING_SEED`), disjoint from the selection starts of ``pbc-train`` (seed 1000), the gain-tuning
starts (2000) and the test starts (0), plus 1 m per failed evaluation episode.

    python experiments/tune_pure_rl.py --task track --trials 8 --timesteps 250000    # about 12 min on 1 core
    python experiments/tune_pure_rl.py --task stabilize --trials 8 --timesteps 250000
    python experiments/tune_pure_rl.py --algo sac --task track --trials 6 --timesteps 100000

Writes ``<out>/<task>/trials.csv`` (every trial: parameters, score, wall time), ``<out>/<task>/best.json`` (the
best trial's ``pbc-train`` arguments, what ``agents.protocol.compare.AGENTS["pure"]`` uses) and the study database;
``--algo sac`` writes ``<out>/<task>-sac/`` (what ``AGENTS["pure-sac"]`` uses).
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import optuna
import tyro

from agents.training.pbc_train import Args as TrainArgs
from agents.training.pbc_train import train
from pbc_envs.robot_tasks import EPISODE_SECONDS
from pbc_eval.files import atomic_write_text

#: Seed of the tuning starts (tests use 0, pbc-train's selection 1000, the gain tuning 2000).
TUNING_SEED = 3000
#: The comparison's fixed settings of the pure agent (what is not searched).
FIXED = dict(
    mode="pure",
    algo="ppo",
    scenario="randomized",
    vector_env=True,
    n_envs=64,
    normalize_observation=True,
    normalize_reward=True,
    keep_best=True,
    select_on="rmse",
)
#: The same for SAC (``agents.protocol.compare.SAC_SETTINGS``: 16 native vector robots, one gradient step per vector
#: step, the input normalized, the reward not: SAC's targets are not return-normalized).
FIXED_SAC = {**{k: v for k, v in FIXED.items() if k != "normalize_reward"}, "algo": "sac", "n_envs": 16}


@dataclass
class Args:
    """Arguments of ``experiments/tune_pure_rl.py``."""

    task: Literal["track", "stabilize"] = "track"
    """task to tune the pure agent on"""
    algo: Literal["ppo", "sac"] = "ppo"
    """the pure agent's algorithm (its search space: :func:`suggest` or :func:`suggest_sac`)"""
    trials: int = 8
    """Optuna trials in the study (a resumed study runs only the missing ones)"""
    timesteps: int = 250_000
    """env steps per trial"""
    eval_every: int = 50_000
    """periodic evaluation period of each trial (its score is the best one)"""
    eval_episodes: int = 32
    """tuning starts per evaluation"""
    eval_seconds: float = EPISODE_SECONDS
    """length of each evaluation episode (s): the envs' 60 s (the tests' tiny searches: shorter)"""
    seed: int = 0
    """seed of the TPE sampler and of every trial's training"""
    out: Path = Path("results/pure_tuning")
    """where the study, the trials table and the best arguments go"""


def suggest(trial: optuna.Trial) -> dict:
    """The searched hyperparameters (``pbc-train`` field names)."""
    width = trial.suggest_categorical("width", [64, 128, 256])
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-3, log=True),
        "gamma": trial.suggest_categorical("gamma", [0.98, 0.99, 0.995]),
        "n_steps": trial.suggest_categorical("n_steps", [32, 64, 128]),
        "batch_size": trial.suggest_categorical("batch_size", [256, 512, 1024, 2048]),
        "n_epochs": trial.suggest_categorical("n_epochs", [5, 10, 20]),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
        "initial_log_std": trial.suggest_float("initial_log_std", -1.5, 0.0),
        "net_arch": (width, width),
        "history": trial.suggest_categorical("history", [0, 1]),
    }


def suggest_sac(trial: optuna.Trial) -> dict:
    """The searched SAC hyperparameters (``pbc-train`` field names), the training reward's sharpness included
    (``cost_bound`` 0 is the env's b = 10). Not the initial log-std: a pure SAC actor's log-std is a layer of its
    input that ``pbc-train`` sets only for residual learners (:func:`agents.residual.training.zero_init_residual`),
    so it would be a dead dimension of the search."""
    width = trial.suggest_categorical("width", [64, 128, 256])
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-3, log=True),
        "gamma": trial.suggest_categorical("gamma", [0.98, 0.99, 0.995]),
        "ent_coef": trial.suggest_categorical("ent_coef", ["auto_0.001", "auto_0.01", "auto_0.1"]),
        "net_arch": (width, width),
        "history": trial.suggest_categorical("history", [0, 1]),
        "cost_bound": trial.suggest_categorical("cost_bound", [0.0, 1.0]),
    }


#: Per algorithm: the search space, the fixed settings and the folder suffix of its study.
SEARCHES = {"ppo": (suggest, FIXED, ""), "sac": (suggest_sac, FIXED_SAC, "-sac")}


def folder_of(args: Args) -> Path:
    """The study's folder: ``<out>/<task>`` (PPO) or ``<out>/<task>-sac``."""
    return args.out / f"{args.task}{SEARCHES[args.algo][2]}"


def objective(trial: optuna.Trial, args: Args) -> float:
    space, fixed, _ = SEARCHES[args.algo]
    params = space(trial)
    run = TrainArgs(
        task=args.task,
        **fixed,
        **params,
        timesteps=args.timesteps,
        seed=args.seed,
        out=folder_of(args) / "runs",
        run_name=f"trial-{trial.number}",
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        eval_seconds=args.eval_seconds,
        eval_seed=TUNING_SEED,
        progress=False,
    )
    shutil.rmtree(run.out / run.run_name, ignore_errors=True)  # a trial killed mid-way starts over
    started = time.perf_counter()
    summary = train(run)
    selected = summary["selected"]
    score = selected["rmse_position"] + selected["failures"]
    trial.set_user_attr("wall_s", round(time.perf_counter() - started, 1))
    trial.set_user_attr("failures", int(selected["failures"]))
    trial.set_user_attr("selected_step", int(summary["selected_step"]))
    return score


def write_tables(study: optuna.Study, args: Args) -> dict:
    folder = folder_of(args)
    space, fixed, _ = SEARCHES[args.algo]
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    columns = sorted({name for t in done for name in t.params})
    table = io.StringIO(newline="")
    writer = csv.writer(table)
    writer.writerow(["trial", "score", *columns, "failures", "selected_step", "wall_s"])
    for t in done:
        attrs = t.user_attrs
        writer.writerow(
            [t.number, t.value, *(t.params.get(c) for c in columns)]
            + [attrs.get("failures"), attrs.get("selected_step"), attrs.get("wall_s")]
        )
    atomic_write_text(folder / "trials.csv", table.getvalue())
    best = study.best_trial
    result = {
        "task": args.task,
        "score": best.value,
        "trial": best.number,
        "pbc_train": space(optuna.trial.FixedTrial(best.params)),
        "fixed": fixed,
        "budget": {
            "trials": len(done),
            "timesteps_per_trial": args.timesteps,
            "wall_s": round(sum(t.user_attrs.get("wall_s", 0.0) for t in done), 1),
            "tuning_seed": TUNING_SEED,
            "eval_episodes": args.eval_episodes,
            **({"eval_seconds": args.eval_seconds} if args.eval_seconds != EPISODE_SECONDS else {}),
        },
        "library": f"optuna {optuna.__version__}",
    }
    atomic_write_text(folder / "best.json", json.dumps(result, indent=2) + "\n")
    return result


def main() -> None:
    args = tyro.cli(Args)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    folder = folder_of(args)
    folder.mkdir(parents=True, exist_ok=True)
    study = optuna.create_study(
        direction="minimize",
        sampler=optuna.samplers.TPESampler(seed=args.seed, n_startup_trials=4),
        study_name=f"pure-{args.algo}-{args.task}",
        storage=f"sqlite:///{folder / 'optuna.db'}",
        load_if_exists=True,
    )
    finished = sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    for trial in study.trials:  # a trial that was running when the search was killed is re-run
        if trial.state == optuna.trial.TrialState.RUNNING:
            study.enqueue_trial(trial.params, skip_if_exists=False)
    study.optimize(lambda trial: objective(trial, args), n_trials=max(0, args.trials - finished))
    print(json.dumps(write_tables(study, args), indent=2))


if __name__ == "__main__":
    main()
