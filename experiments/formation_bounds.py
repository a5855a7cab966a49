"""How far below the tuned formation PBC can any follower law of this project take the formation error under
``combined``? The reference rows for the formation residual's goal (its base is the tuned PBC's follower law).

On the formation residual's test starts (``formation_v0``, track mode, the leader scripted with its tuned PBC,
starts ``reset(seed=k)`` for k < ``test_starts``, as :mod:`experiments.formation_residual`) and under ``nominal``
and ``combined``, the followers' formation-error RMSE |p_i − p_L − r_i| (per start, the mean over followers) of:

* the tuned formation PBC (the residual's base);
* the same law built for the true plant of ``combined`` (its heavy mass and inertias instead of the paper's: the
  model oracle; the unmodelled damping, delay and sensor noise stay);
* the follower laws with the leader's motion as feed-forward (``follower_law="leader-tracking"`` and
  ``"leader-pose-tracking"``, :class:`baselines.PBCFormation`, the leader's state communicated);
* the tuned law with follower gains searched on ``combined`` itself (the gain oracle): Optuna TPE (seed 0,
  ``trials`` trials, the tuned preset enqueued first) over the tracker gains, log-uniform in ``gain_range``, on
  ``tuning_starts`` starts of seed 2000 (disjoint from the test starts), objective mean RMSE + 10 per failure.

IQM over the starts with its 95 % stratified-bootstrap interval and the change against the tuned PBC under the
same scenario (:mod:`agents.protocol.statistics`, rliable).

    python experiments/formation_bounds.py                        # about 12 min on one core
    python experiments/formation_bounds.py --test-starts 4 --tuning-starts 2 --trials 2 --out /tmp/bounds

Writes ``<out>/formation_bounds.json`` and ``<out>/formation_bounds.md``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import optuna
import tyro

from agents.formation.followers import env_kwargs, formation_scores
from agents.protocol import statistics
from baselines import PBCStabilizer, PBCTracker, TrackerGains
from baselines.pbc_formation import PBCFormation
from pbc_envs import formation_v0
from pbc_envs.scenarios import HEAVY_PARAMS
from pbc_eval.files import atomic_write_text

#: Seeds of the gain search's starts (the test starts are 0, 1, …; the residual's selection starts 1000, …).
TUNING_SEED = 2000
SCENARIOS = ("nominal", "combined")
#: The row every other one is compared with.
BASE_ROW = "tuned PBC (the residual's base)"


@dataclass
class Args:
    """Arguments of ``experiments/formation_bounds.py``."""

    test_starts: int = 100
    """test starts (``reset(seed=k)``, k < test_starts: the formation residual's)"""
    tuning_starts: int = 12
    """starts of the gain search (seeds 2000, 2001, …)"""
    trials: int = 40
    """Optuna trials of the gain search"""
    gain_range: tuple[float, float] = (0.2, 2000.0)
    """log-uniform range of every searched gain (the tuned preset's lie near 100)"""
    out: Path = Path("results/formation-bounds")
    """where the JSON and the table go"""


def follower_policy(kwargs: dict[str, Any], **law: Any) -> PBCFormation:
    """The formation PBC of an env with ``kwargs``; ``law``: :meth:`PBCFormation.for_env` arguments."""
    return PBCFormation.for_env(formation_v0.parallel_env(**kwargs), **law)


def with_follower_gains(gains: TrackerGains) -> dict[str, Any]:
    """The tuned leader and the paper follower law with these tracker gains."""
    tuned = {"stabilizer_gains": PBCStabilizer.preset("tuned"), "tracker_gains": PBCTracker.preset("tuned")}
    return {**tuned, "follower_gains": gains}


def search_follower_gains(args: Args) -> tuple[TrackerGains, optuna.Study]:
    """The gain oracle: tracker gains of the followers searched under ``combined`` (module docstring)."""
    kwargs = env_kwargs("track", "combined")
    starts = list(range(TUNING_SEED, TUNING_SEED + args.tuning_starts))
    low, high = args.gain_range

    def gains_of(params: dict[str, float]) -> TrackerGains:
        return TrackerGains(
            position_weight=params["position_weight"],
            heading_weight=params["heading_weight"],
            damping_gain=(params["c_v"], params["c_omega"]),
        )

    def objective(trial: optuna.Trial) -> float:
        params = {
            name: trial.suggest_float(name, low, high, log=True)
            for name in ("position_weight", "heading_weight", "c_v", "c_omega")
        }
        scores = formation_scores(
            follower_policy(kwargs, **with_follower_gains(gains_of(params))), kwargs, starts, "tuned"
        )
        return scores["rmse"] + 10.0 * scores["failures"]

    preset = PBCTracker.preset("tuned")
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=0))
    study.enqueue_trial({"position_weight": preset.position_weight, "heading_weight": preset.heading_weight,
                         "c_v": preset.damping_gain[0], "c_omega": preset.damping_gain[1]})  # fmt: skip
    study.optimize(objective, n_trials=args.trials)
    return gains_of(study.best_params), study


def main() -> None:
    args = tyro.cli(Args)
    # seeding: every start is reset(seed=k); the search's sampler has seed 0; the bootstrap intervals seed 0
    args.out.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    test = list(range(args.test_starts))
    started = time.perf_counter()
    best_gains, study = search_follower_gains(args)
    search_seconds = time.perf_counter() - started
    communicated = {"follower_observation": "leader_state"}
    rows: dict[str, dict[str, Any]] = {}
    for scenario in SCENARIOS:
        kwargs = env_kwargs("track", scenario)
        candidates: dict[str, tuple[Any, dict[str, Any]]] = {
            BASE_ROW: (None, kwargs),
            "follower gains searched on combined": (follower_policy(kwargs, **with_follower_gains(best_gains)), kwargs),
        }
        if scenario == "combined":
            oracle = {**kwargs, "nominal_params": HEAVY_PARAMS}
            candidates["tuned PBC built for the true plant"] = (follower_policy(oracle, gains="tuned"), oracle)
        for law in ("leader-tracking", "leader-pose-tracking"):
            law_kwargs = {**kwargs, **communicated}
            candidates[f"follower law {law}"] = (
                follower_policy(law_kwargs, gains="tuned", follower_law=law),
                law_kwargs,
            )
        for name, (policy, policy_kwargs) in candidates.items():
            scores = formation_scores(policy, policy_kwargs, test, "tuned")
            rows.setdefault(name, {})[scenario] = {
                "per_start_rmse": scores["per_start_rmse"],
                "failures": scores["failures"],
            }
    for name, by_scenario in rows.items():
        for scenario, entry in by_scenario.items():
            entry["iqm"] = statistics.iqm_interval([entry["per_start_rmse"]])
            if name != BASE_ROW:
                entry["change"] = statistics.change_interval(
                    [entry["per_start_rmse"]], [rows[BASE_ROW][scenario]["per_start_rmse"]]
                )
    results = {
        "args": {**asdict(args), "out": str(args.out)},
        "search": {
            "best_gains": asdict(best_gains),
            "best_value": study.best_value,
            "preset_value": study.trials[0].value,
            "wall_s": round(search_seconds, 1),
        },
        "rows": rows,
        "wall_s": round(time.perf_counter() - started, 1),
    }
    atomic_write_text(args.out / "formation_bounds.json", json.dumps(results, indent=2) + "\n")
    atomic_write_text(args.out / "formation_bounds.md", markdown(results))
    print(markdown(results))


def markdown(results: dict[str, Any]) -> str:
    """The table of ``formation_bounds.md``."""
    args, search = results["args"], results["search"]
    lines = [
        f"Formation followers (track), formation-error RMSE (m) from {args['test_starts']} test starts: IQM "
        "[95 % CI] (rliable) and the change against the tuned PBC under the same scenario. Gain search: "
        f"{args['trials']} TPE trials on {args['tuning_starts']} starts of seed {TUNING_SEED} under `combined`, "
        f"gains in {args['gain_range']}, {search['wall_s']:.0f} s; best objective {search['best_value']:.4f} "
        f"against the tuned preset's {search['preset_value']:.4f}.",
        "",
    ]
    lines += statistics.interval_table(results["rows"], SCENARIOS, "follower law")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
