"""Formation rows of ``pbc-eval``: the paper's formation scenarios (Fig. 3, Figs. 7–8) run with the PBC.

Uses :func:`pbc_eval.formation.run_formation_scenario` (leader PBC + follower formation laws on
:mod:`pbc_envs.formation_v0`) and :func:`pbc_eval.formation_figures.plot_formation`; the metrics are the pure
functions of :mod:`pbc_eval.harness` applied to the formation error |p_i − p_L − r_i| of the followers.
Only the paper scenario (documented initial states) is run: the formation env has no seeded scenario set here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.pbc_formation import PBCFormation
from baselines.pbc_stabilizer import StabilizerGains
from baselines.pbc_tracker import TrackerGains
from pbc_envs import formation_v0
from pbc_envs.robot_tasks import ACTION_LIMITS, DT
from pbc_eval.harness import control_effort, rmse, saturation_fraction, settling_time, storage_rises

__all__ = [
    "FormationResult",
    "run_formation_scenario",
    "FormationEvaluation",
    "evaluate_formation",
    "formation_row",
    "TASKS",
]


@dataclass
class FormationResult:
    """Time series of a closed-loop formation run (all arrays float64; robot axis: leader first).

    Attributes:
        mode: ``"stabilize"`` or ``"track"``. robots: ``["leader", "follower_0", …]``. dt: control period (s).
        offsets: r_i, (n_followers, 3).
        times: (T + 1,) s. states: (T + 1, n_robots, 5) ``[x, y, θ, v, ω]``.
        targets: (T + 1, n_robots, 3): the leader's goal (origin or q_d(t)) and q_L + r_i for followers.
        formation_errors: (T + 1, n_followers) |p_i − p_L − r_i| (m).
        storages: (T + 1, n_robots) closed-loop Ĥ of each agent's law (J).
        actions: (T, n_robots, 2) normalized actions. reference: (T + 1, 3) q_d(t) (track) or zeros.
    """

    mode: str
    robots: list[str]
    dt: float
    offsets: NDArray[np.float64]
    times: NDArray[np.float64]
    states: NDArray[np.float64]
    targets: NDArray[np.float64]
    formation_errors: NDArray[np.float64]
    storages: NDArray[np.float64]
    actions: NDArray[np.float64]
    reference: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))

    def error_at(self, seconds: float) -> NDArray[np.float64]:
        """Formation errors of every follower at the sample closest to ``seconds``."""
        return self.formation_errors[int(np.argmin(np.abs(self.times - seconds)))]


def run_formation_scenario(
    mode: str = "track",
    seconds: float = 60.0,
    dt: float = 0.01,
    initial_states: dict[str, ArrayLike] | None = None,
    stabilizer_gains: StabilizerGains | None = None,
    tracker_gains: TrackerGains | None = None,
    slot_centred: bool = True,
    follower_law: str = "paper",
    sampled_data: bool = False,
    **env_kwargs: Any,
) -> FormationResult:
    """Run the paper's formation scenario (Fig. 3 for ``"stabilize"``, Figs. 7–8 for ``"track"``) with the PBC.

    Args:
        mode: ``"stabilize"`` or ``"track"``.
        seconds: Simulated time (s). dt: Control period (s).
        initial_states: Starting states per robot (default :data:`pbc_envs.formation_v0.PAPER_INITIAL_STATES`,
            which only covers the paper's two followers; give all robots for other formations).
        stabilizer_gains, tracker_gains: Controller gains (paper defaults).
        slot_centred: Follower coordinates (:class:`PBCFormation`).
        follower_law: ``"paper"``, ``"leader-tracking"`` or ``"leader-pose-tracking"`` (:class:`PBCFormation`;
            for the last two the env communicates the leader's acceleration, ``follower_observation="leader_state"``).
            sampled_data: the laws' sampled-data form.
        **env_kwargs: Further :class:`~pbc_envs.formation_v0.FormationParallelEnv` arguments (offsets, params, …).

    Returns:
        A :class:`FormationResult`; the episode may end early if a robot fails (then the series are shorter).
    """
    steps = round(seconds / dt)
    if follower_law.startswith("leader-"):
        env_kwargs.setdefault("follower_observation", "leader_state")
    par_env = formation_v0.parallel_env(mode=mode, dt=dt, max_cycles=max(steps, 1), **env_kwargs)
    if initial_states is None:
        initial_states = {
            name: state for name, state in formation_v0.PAPER_INITIAL_STATES[mode].items() if name in par_env.robots
        }
    policy = PBCFormation.for_env(
        par_env, stabilizer_gains, tracker_gains, slot_centred, follower_law=follower_law, sampled_data=sampled_data
    )
    obs, _ = par_env.reset(seed=0, options={"states": initial_states})
    n = len(par_env.robots)
    states, targets, errors, storages, actions, times, reference = [], [], [], [], [], [], []

    def record(observations):
        states.append(par_env.states.copy())
        target = np.empty((n, 3))
        target[0] = par_env.leader_target()
        target[1:] = par_env.formation_targets()
        targets.append(target)
        errors.append(par_env.formation_errors())
        values = policy.storage(observations)
        storages.append([values.get(name, np.nan) for name in par_env.robots])
        times.append(par_env.time)
        reference.append(target[0])

    record(obs)
    for _ in range(steps):
        action = policy.act(obs)
        obs, _, terminations, truncations, _ = par_env.step(action)
        actions.append([action.get(name, np.full(2, np.nan)) for name in par_env.robots])
        record(obs)
        if any(terminations.values()):
            break
    par_env.close()
    return FormationResult(
        mode=mode,
        robots=list(par_env.robots),
        dt=dt,
        offsets=par_env.offsets.copy(),
        times=np.asarray(times),
        states=np.asarray(states),
        targets=np.asarray(targets),
        formation_errors=np.asarray(errors),
        storages=np.asarray(storages, dtype=np.float64),
        actions=np.asarray(actions, dtype=np.float64).reshape(-1, n, 2),
        reference=np.asarray(reference),
    )


@dataclass
class FormationEvaluation:
    """Summary rows, per-episode records (dicts) and the raw result of one formation scenario."""

    summary: list[dict[str, Any]]
    records: list[dict[str, Any]]
    results: list[FormationResult] = field(default_factory=list)
    policy: str = "pbc"

    def write_figures(self, out_dir: Path) -> list[Path]:
        """Paper Figs. 3 / 7–8 via :func:`pbc_eval.formation_figures.plot_formation` (another policy than
        ``"pbc"``: in ``out_dir/<policy>/``, so the paper law's figures stay beside it)."""
        from pbc_eval.formation_figures import plot_formation

        folder = Path(out_dir) if self.policy == "pbc" else Path(out_dir) / self.policy
        folder.mkdir(parents=True, exist_ok=True)
        return [p for result in self.results for p in plot_formation(result, folder)]


#: ``pbc-eval`` policy names of the formation tasks -> :func:`run_formation_scenario` options.
FORMATION_POLICIES: dict[str, dict[str, Any]] = {
    "pbc": {},
    "pbc-leader-tracking": {"follower_law": "leader-tracking"},
    "pbc-leader-pose-tracking": {"follower_law": "leader-pose-tracking"},
    "pbc-sd": {"sampled_data": True},
}


def formation_row(
    task: str,
    result: FormationResult,
    action_limits: np.ndarray,
    tolerance: float,
    wall: float,
    steps: int,
    policy: str = "pbc",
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
        "policy": policy,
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
    mode: str, seconds: float = 60.0, dt: float = 0.05, tolerance: float = 0.05, policy: str = "pbc"
) -> FormationEvaluation:
    """Run the paper formation scenario of ``mode`` (``"stabilize"``/``"track"``) with a policy of
    :data:`FORMATION_POLICIES` and compute its row."""
    start = time.perf_counter()
    result = run_formation_scenario(mode, seconds=seconds, dt=dt, **FORMATION_POLICIES[policy])
    wall = time.perf_counter() - start
    limits = np.asarray(ACTION_LIMITS, dtype=np.float64)  # the paper scenarios run the env's default limits
    row = formation_row(f"formation-{mode}", result, limits, tolerance, wall, round(seconds / dt), policy)
    record = {**row, "scenario": "paper", "kind": "paper", "duration_s": float(result.times[-1])}
    record.pop("scenarios")
    record.pop("episodes")
    return FormationEvaluation([row], [record], [result], policy)


def _runner(mode: str) -> Callable[..., FormationEvaluation]:
    def run(args: Any, progress: Callable[[int], None] | None = None, policy: str = "pbc") -> FormationEvaluation:
        dt = args.dt or DT
        evaluation = evaluate_formation(mode, args.seconds, dt, args.position_tolerance, policy)
        if progress is not None:
            progress((args.episodes + 1) * max(1, round(args.seconds / dt)))
        return evaluation

    return run


#: ``pbc-eval`` task name -> runner(args, progress).
TASKS: dict[str, Callable[..., FormationEvaluation]] = {
    "formation-stabilize": _runner("stabilize"),
    "formation-track": _runner("track"),
}
