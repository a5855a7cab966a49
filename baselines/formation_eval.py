"""Formation rows of ``pbc-eval``: the paper's formation scenarios (Fig. 3, Figs. 7–8) run with the PBC.

Uses :func:`baselines.pbc_formation.run_formation_scenario` (leader PBC + follower formation laws on
:mod:`pbc_envs.formation_v0`) and :func:`baselines.formation_figures.plot_formation`; the metrics are the pure
functions of :mod:`baselines.evaluation` applied to the formation error |p_i − p_L − r_i| of the followers.
Only the paper scenario (documented initial states) is run: the formation env has no seeded scenario set here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from baselines.evaluation import control_effort, rmse, saturation_fraction, settling_time, storage_rises
from baselines.pbc_formation import FormationResult, run_formation_scenario
from pbc_envs import formation_v0

__all__ = ["FormationEvaluation", "evaluate_formation", "formation_row", "TASKS"]


@dataclass
class FormationEvaluation:
    """Summary rows, per-episode records (dicts) and the raw result of one formation scenario."""

    summary: list[dict[str, Any]]
    records: list[dict[str, Any]]
    results: list[FormationResult] = field(default_factory=list)

    def write_figures(self, out_dir: Path) -> list[Path]:
        """Paper Figs. 3 / 7–8 via :func:`baselines.formation_figures.plot_formation`."""
        from baselines.formation_figures import plot_formation

        Path(out_dir).mkdir(parents=True, exist_ok=True)
        return [p for result in self.results for p in plot_formation(result, out_dir)]


def formation_row(
    task: str, result: FormationResult, action_limits: np.ndarray, tolerance: float, wall: float, steps: int
) -> dict[str, Any]:
    """Metrics of one formation run; errors are over the followers (max of the per-follower values)."""
    errors = result.formation_errors  # (T + 1, n_followers)
    leader_error = np.hypot(*(result.states[:, 0, :2] - result.targets[:, 0, :2]).T)
    inputs = np.nan_to_num(np.clip(result.actions, -1.0, 1.0)) * action_limits
    finite_storage = [result.storages[:, i] for i in range(result.storages.shape[1])]
    rises = [storage_rises(values[np.isfinite(values)]) for values in finite_storage]
    taken = result.actions.shape[0]
    return {
        "task": task,
        "policy": "pbc",
        "scenarios": "paper",
        "episodes": 1,
        "rmse_position": float(max(rmse(errors[:, i]) for i in range(errors.shape[1]))),
        "final_position_error": float(np.max(errors[-1])),
        "settled": float(np.isfinite(settling_time(result.times, errors, tolerance))),
        "settling_time": settling_time(result.times, errors, tolerance),
        "control_effort": control_effort(inputs.reshape(taken, -1), result.dt),
        "saturation_fraction": saturation_fraction(result.actions.reshape(taken, -1)),
        "storage_max_rise": float(max(r[0] for r in rises)),
        "storage_rises": float(sum(r[1] for r in rises)),
        "failures": int(taken < steps),
        "wall_time_s": wall,
        "leader_error_at_T": float(leader_error[-1]),
        "formation_error_at_T": float(np.max(errors[-1])),
    }


def evaluate_formation(
    mode: str, seconds: float = 60.0, dt: float = 0.05, tolerance: float = 0.05
) -> FormationEvaluation:
    """Run the paper formation scenario of ``mode`` (``"stabilize"``/``"track"``) and compute its row."""
    start = time.perf_counter()
    result = run_formation_scenario(mode, seconds=seconds, dt=dt)
    wall = time.perf_counter() - start
    env = formation_v0.parallel_env(mode=mode, dt=dt)
    limits = np.asarray(env.action_limits, dtype=np.float64)
    env.close()
    row = formation_row(f"formation-{mode}", result, limits, tolerance, wall, round(seconds / dt))
    record = {**row, "scenario": "paper", "kind": "paper", "duration_s": float(result.times[-1])}
    record.pop("scenarios")
    record.pop("episodes")
    return FormationEvaluation([row], [record], [result])


def _runner(mode: str) -> Callable[..., FormationEvaluation]:
    def run(args: Any, progress: Callable[[int], None] | None = None) -> FormationEvaluation:
        dt = args.dt or 0.05
        evaluation = evaluate_formation(mode, args.seconds, dt, args.position_tolerance)
        if progress is not None:
            progress((args.episodes + 1) * max(1, round(args.seconds / dt)))
        return evaluation

    return run


#: ``pbc-eval`` task name -> runner(args, progress).
TASKS: dict[str, Callable[..., FormationEvaluation]] = {
    "formation-stabilize": _runner("stabilize"),
    "formation-track": _runner("track"),
}
