"""Certified energy shaping as a learner: CMA-ES over the learned potential w_φ of a PBC (``pbc-train --mode
shaping``, ``experiments/learned_potential.py``).

Every parameter vector φ is a valid Theorem 1 law (:mod:`baselines.learned_potential`: w_φ ≥ 0 with its minimum
and zero gradient at the target), so the search cannot break the energy balance; it only ranks laws. Why CMA-ES
and not SB3: the learned object is a potential whose *gradient* enters the input — one function of q̄ shared by
every state, not an action per step; a Gaussian SB3 policy would explore by adding noise to the input (leaving the
certified structure during training) and would need a custom policy class differentiating W_φ inside the actor.
A black-box search on the episode cost (Optuna's ``CmaEsSampler``) searches φ directly.

Each candidate is scored on ``training_starts`` episodes of the training scenario (starts of seed 4000 + seed);
the result is the preset (φ with B = 0) or the search's best, whichever has the lower no-harm score
(:func:`agents.scoring.no_harm_score`) on the selection starts (seed 1000) of the training scenario and the nominal
plant. The study lives in an SQLite file, so a killed search resumes with its finished candidates.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from agents.scoring import no_harm_score, scenario_scores
from baselines import PBCStabilizer, PBCTracker
from baselines.learned_potential import PotentialShape, ShapedPBC
from pbc_envs.scenarios import make_env
from pbc_eval.files import atomic_write_text

__all__ = [
    "LAWS",
    "TRAINING_STARTS",
    "HIDDEN",
    "BOUND",
    "shaped_law",
    "search",
    "search_shape",
    "select",
    "select_shape",
    "train_run",
    "load_shape",
    "load_saved",
]

LAWS = {"stabilize": PBCStabilizer, "track": PBCTracker}
#: Training episodes per candidate (their starts: seed 4000 + the run's seed).
TRAINING_STARTS = 16
#: Hidden units of h_φ.
HIDDEN = 8
#: |φ_i| ≤ BOUND, the search box.
BOUND = 3.0
#: What a shape file holds (``<run>/shape.json``; its kind in :mod:`agents.registry`, :func:`load_saved` reads it).
KIND = "pbc-envs learned potential"


def shaped_law(task: str, theta: np.ndarray, hidden: int = HIDDEN, base: str = "tuned") -> ShapedPBC:
    """The ``base`` preset law of ``task`` (built for the nominal env) with w_φ of the flat vector ``theta``."""
    law = LAWS[task].for_env(make_env(task, "nominal"), gains=base)
    return ShapedPBC(law, PotentialShape.from_vector(theta, hidden=hidden))


def search_shape(
    cost: Callable[[np.ndarray], float],
    seed: int,
    trials: int,
    hidden: int = HIDDEN,
    bound: float = BOUND,
    storage: str | None = None,
    on_trial: Any = None,
) -> dict[str, Any]:
    """CMA-ES over the flat φ of :class:`~baselines.learned_potential.PotentialShape` minimizing ``cost(φ)``
    (``trials`` candidates in all, a resumed study runs the missing ones; the search starts at φ = 0, the preset);
    returns the best φ and the search's record. ``on_trial(number, value, seconds)`` is called after each new
    candidate. Any law: the single robot's (:func:`search`) or the formation followers'
    (``experiments/formation_residual.py --learner shaping``)."""
    import optuna

    names = [f"phi_{i:02d}" for i in range(PotentialShape.size(hidden))]
    with warnings.catch_warnings():
        # x0 and sigma0 are deprecated since Optuna 4.9 (removed in 6, hence the extra's "<6"); the search must
        # start at the preset (φ = 0), which only x0 says
        warnings.filterwarnings("ignore", message=r"`(x0|sigma0)` has been deprecated", category=FutureWarning)
        sampler = optuna.samplers.CmaEsSampler(x0=dict.fromkeys(names, 0.0), sigma0=0.5, seed=seed)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        direction="minimize", sampler=sampler, storage=storage, study_name="shaping", load_if_exists=True
    )
    began = time.perf_counter()

    def objective(trial: optuna.Trial) -> float:
        return cost(np.array([trial.suggest_float(name, -bound, bound) for name in names]))

    def report(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        if on_trial is not None and trial.state == optuna.trial.TrialState.COMPLETE:
            completed = len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)))
            on_trial(completed - 1, trial.value, time.perf_counter() - began)

    finished = len([t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE])
    study.optimize(objective, n_trials=max(0, trials - finished), callbacks=[report])
    best = np.array([study.best_params[name] for name in names])
    completed = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    return {"theta": best.tolist(), "train_value": study.best_value, "train_seconds": time.perf_counter() - began,
            "first_value": completed[0].value}  # fmt: skip


def search(
    task: str,
    seed: int,
    trials: int,
    scenario: str = "randomized",
    training_starts: int = TRAINING_STARTS,
    hidden: int = HIDDEN,
    bound: float = BOUND,
    base: str = "tuned",
    storage: str | None = None,
    on_trial: Any = None,
) -> dict[str, Any]:
    """:func:`search_shape` of the single-robot law of ``task``: each candidate's cost is its position RMSE on
    ``training_starts`` episodes of ``scenario`` (starts of seed 4000 + ``seed``) plus 10 per failed episode."""

    def cost(theta: np.ndarray) -> float:
        scores = scenario_scores(shaped_law(task, theta, hidden, base), task, scenario, training_starts, 4000 + seed)
        return scores["rmse_position"] + 10.0 * scores["failures"]

    return search_shape(cost, seed, trials, hidden, bound, storage, on_trial)


def select_shape(theta: np.ndarray, rmse: Callable[[np.ndarray], dict[str, float]]) -> tuple[np.ndarray, bool, float]:
    """The preset (φ with B = 0, i.e. all zeros) or ``theta``, by :func:`agents.scoring.no_harm_score` of
    ``rmse(φ)`` (RMSE per validation scenario on the selection starts); ``(φ, learned?, score)``."""
    preset = np.zeros_like(theta)
    score = no_harm_score(rmse(theta), rmse(preset))
    return (theta, True, score) if score < 1.0 else (preset, False, score)


def select(
    task: str,
    theta: np.ndarray,
    selection_starts: int = 32,
    scenario: str = "randomized",
    hidden: int = HIDDEN,
    base: str = "tuned",
    selection_seed: int = 1000,
) -> tuple[np.ndarray, bool, float]:
    """:func:`select_shape` for the single-robot law of ``task`` on ``selection_starts`` starts of
    ``selection_seed`` under ``scenario`` and the nominal plant."""

    def rmse(candidate: np.ndarray) -> dict[str, float]:
        law = shaped_law(task, candidate, hidden, base)
        return {s: scenario_scores(law, task, s, selection_starts, selection_seed)["rmse_position"]
                for s in (scenario, "nominal")}  # fmt: skip

    return select_shape(theta, rmse)


def load_shape(path: str | Path) -> ShapedPBC:
    """The law of a shape file written by ``pbc-train --mode shaping`` (or the experiment)."""
    record = json.loads(Path(path).read_text())
    if record.get("kind") not in (KIND, None) or "theta" not in record or "task" not in record:
        raise ValueError(f"{path} is not a learned-potential file (expected the keys kind, task, theta)")
    return shaped_law(record["task"], np.asarray(record["theta"]), record.get("hidden", HIDDEN),
                      record.get("base", "tuned"))  # fmt: skip


def load_saved(path: str | Path, record: dict[str, Any], env: Any = None, device: str = "cpu") -> ShapedPBC:
    """The law of a shape file whose record is ``record`` (the loader of the ``pbc-envs learned potential`` kind of
    :mod:`agents.registry`; ``env`` and ``device`` are not used: the law is built for the nominal env)."""
    return load_shape(path)


def train_run(args: Any, run_dir: Path) -> dict[str, Any]:
    """``pbc-train --mode shaping``: the search for ``args.timesteps`` env steps of candidates (each
    ``TRAINING_STARTS`` episodes), the no-harm selection on ``args.eval_episodes`` starts of ``args.eval_seed``, and
    the run folder: ``args.json``, ``evaluations.csv`` (one row per candidate: env steps so far, wall time, its
    cost), ``study.db`` (the Optuna study: ``--resume`` continues it; wall times restart at 0 in a resumed
    process), ``shape.json`` (what ``pbc-eval --policy`` loads) and ``summary.json``."""
    import dataclasses

    episode_steps = make_env(args.task, args.scenario).unwrapped.config.episode_steps
    per_trial = TRAINING_STARTS * episode_steps
    trials = max(1, args.timesteps // per_trial)
    evaluations = run_dir / "evaluations.csv"
    if args.resume is None:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run_dir / "args.json", json.dumps(dataclasses.asdict(args), default=str, indent=2))
        atomic_write_text(evaluations, "step,wall_s,training_cost\n")
    # on --resume the study keeps its finished candidates and the log its rows; the new candidates are appended

    def log(number: int, value: float, seconds: float) -> None:
        with evaluations.open("a") as handle:
            handle.write(f"{(number + 1) * per_trial},{seconds:.2f},{value}\n")

    record = search(args.task, args.seed, trials, args.scenario, base=args.base,
                    storage=f"sqlite:///{run_dir / 'study.db'}", on_trial=log)  # fmt: skip
    theta, learned, score = select(args.task, np.array(record["theta"]), args.eval_episodes, args.scenario,
                                   base=args.base, selection_seed=args.eval_seed)  # fmt: skip
    shape = {"kind": KIND, "task": args.task, "base": args.base, "hidden": HIDDEN, "theta": theta.tolist(),
             "searched_theta": record["theta"], "selected": "learned" if learned else "preset",
             "no_harm_score": score}  # fmt: skip
    atomic_write_text(run_dir / "shape.json", json.dumps(shape, indent=2))
    summary = {"run_dir": str(run_dir), "model": str(run_dir / "shape.json"), "timesteps": trials * per_trial,
               "train_seconds": round(record["train_seconds"], 1), "candidates": trials,
               "train_value": record["train_value"], "first_value": record["first_value"],
               "selected": shape["selected"], "no_harm_score": score}  # fmt: skip
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2))
    return summary
