r"""Evaluation harness: run any policy with stable-baselines3's ``predict`` protocol on named scenario sets.

One call, :func:`evaluate`, rolls a policy out on a task's scenarios (the paper's scenario plus N seeded random
initial conditions) and returns per-episode :class:`EpisodeRecord` s, the sampled :class:`Trajectory` s and an
aggregate over each scenario kind. A policy is anything with ``predict(obs, state, episode_start,
deterministic) -> (action, state)`` (PBC, classical laws, SB3 models, residual agents), a factory
``env -> policy`` (e.g. ``PBCStabilizer.for_env``), or a built-in name (``"pbc"``, ``"kanayama"``, ``"polar"``).

Metrics (pure functions below, tested on synthetic signals), with samples t_k = k·dt, k = 0..T:

* ``rmse_position`` = √(mean_k e_p(t_k)²), e_p = |p − p_d| (m); ``rmse_heading`` likewise for
  e_θ = wrap(θ − θ_d) (rad).
* ``final_position_error``, ``final_heading_error``: e_p, |e_θ| at the last sample.
* ``settling_time``: the first t_k after which e_p ≤ tol_p **and** |e_θ| ≤ tol_θ at every later sample
  (NaN when the last sample is outside the band).
* ``control_effort`` = ∫|u|² dt = Σ_k |u_k|² dt, exact for the zero-order-held inputs u = a ⊙ action_limits
  (N²·s, with N·m counted as N).
* ``saturation_fraction``: fraction of steps where some |a_i| ≥ 1 (the policy asked for at least the limit).
* ``episode_return``: sum of the env rewards.
* ``storage_max_rise``, ``storage_rises``: for a policy with a storage function Ĥ (``storage_function``):
  max_k (Ĥ_{k+1} − Ĥ_k)⁺ and the number of steps where Ĥ rose by more than
  ``storage_tolerance``·(1 + |Ĥ_k|) (the continuous-time law guarantees dĤ/dt ≤ 0; sampling, saturation and
  unmodelled effects can break it). NaN for policies without one.
* ``wall_time_s``: wall-clock seconds of the lockstep rollout divided by the number of its episodes (the only
  non-reproducible number).

The scenarios of a task run in lockstep: one batched ``predict`` call per control step for all episodes.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

import pbc_envs  # noqa: F401  (registers the envs)
from baselines import pbc_for_env
from pbc_envs.tasks import wrap_angle
from pbc_envs.wrappers import SensedObservation, SensedVectorObservation

__all__ = [
    "TaskSpec",
    "Scenario",
    "Trajectory",
    "EpisodeRecord",
    "EvaluationResult",
    "TASKS",
    "BUILTIN_POLICIES",
    "scenario_set",
    "evaluate",
    "make_policy",
    "evaluate_batch",
    "BATCH_METRICS",
    "rmse",
    "settling_time",
    "control_effort",
    "saturation_fraction",
    "storage_rises",
    "aggregate",
    "METRIC_UNITS",
]

# --------------------------------------------------------------------------------------------------------------
# Pure metric functions
# --------------------------------------------------------------------------------------------------------------


def rmse(errors: ArrayLike) -> float:
    """Root mean square √(mean e²) of a sampled error signal; NaN for an empty one."""
    values = np.asarray(errors, dtype=np.float64)
    return float(np.sqrt(np.mean(values**2))) if values.size else math.nan


def settling_time(times: ArrayLike, errors: ArrayLike, tolerance: float) -> float:
    """First time after which ``errors`` stays ≤ ``tolerance`` for every later sample (NaN if it never does).

    Args:
        times: Sample times, shape (K,), increasing.
        errors: Non-negative error samples, shape (K,) (or (K, j): all columns must be in the band).
        tolerance: Width of the band, same unit as ``errors``.
    """
    times = np.asarray(times, dtype=np.float64)
    errors = np.asarray(errors, dtype=np.float64)
    if errors.ndim > 1:
        errors = np.max(errors, axis=tuple(range(1, errors.ndim)))
    if times.shape != errors.shape or times.size == 0:
        raise ValueError(f"times and errors must have the same non-empty length, got {times.shape}, {errors.shape}")
    outside = ~(errors <= tolerance)  # NaN counts as outside
    if not outside.any():
        return float(times[0])
    last_outside = int(np.flatnonzero(outside)[-1])
    return math.nan if last_outside == times.size - 1 else float(times[last_outside + 1])


def control_effort(inputs: ArrayLike, dt: float) -> float:
    """∫|u|² dt for inputs held constant over each step of ``dt`` seconds, inputs shape (T, m)."""
    inputs = np.asarray(inputs, dtype=np.float64)
    return float(np.sum(inputs**2) * dt)


def saturation_fraction(actions: ArrayLike, threshold: float = 1.0 - 1e-6) -> float:
    """Fraction of steps where some normalized action component has |a_i| ≥ ``threshold``; actions (T, m)."""
    actions = np.asarray(actions, dtype=np.float64)
    if actions.shape[0] == 0:
        return math.nan
    return float(np.mean(np.any(np.abs(actions) >= threshold, axis=-1)))


def storage_rises(values: ArrayLike, tolerance: float = 1e-6) -> tuple[float, int]:
    """``(max rise, count)`` of a sampled storage function Ĥ_k.

    max rise = max(0, max_k(Ĥ_{k+1} − Ĥ_k)); count = #{k : Ĥ_{k+1} − Ĥ_k > tolerance·(1 + |Ĥ_k|)}.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.size < 2:
        return 0.0, 0
    rises = np.diff(values)
    threshold = tolerance * (1.0 + np.abs(values[:-1]))
    return float(max(0.0, np.max(rises))), int(np.sum(rises > threshold))


# --------------------------------------------------------------------------------------------------------------
# Tasks, scenarios, policies
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TaskSpec:
    """A named evaluation task.

    Attributes:
        name: Short name used on the command line.
        env_id: Gymnasium id.
        paper_state: Initial state [x, y, θ, v, ω] of the paper's scenario.
        paper_figures: Which paper figures the paper scenario reproduces.
        error_key: ``info`` key with the position error (m); ``heading_error`` is read as well.
        target_key: ``info`` key with the target pose (None: the origin).
        env_kwargs: Keyword arguments for ``gym.make``.
    """

    name: str
    env_id: str
    paper_state: tuple[float, ...]
    paper_figures: str
    error_key: str
    target_key: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)


TASKS: dict[str, TaskSpec] = {
    "stabilize": TaskSpec(
        "stabilize", "pbc_envs/DiffDriveStabilize-v2", (1.0, 1.0, math.pi / 4, 0.0, 0.0), "Fig. 2", "pose_error"
    ),
    "track": TaskSpec(
        "track", "pbc_envs/DiffDriveTrack-v2", (0.0, 0.0, 0.0, 0.0, 0.0), "Figs. 5-6", "tracking_error", "reference"
    ),
}


def _tuned_pbc_for_env(env: gym.Env):
    return pbc_for_env(env, "tuned")


def _sampled_pbc_for_env(env: gym.Env):
    return pbc_for_env(env, "paper", sampled_data=True)


def _sampled_tuned_pbc_for_env(env: gym.Env):
    return pbc_for_env(env, "tuned", sampled_data=True)


def _kanayama_for_env(env: gym.Env):
    from baselines.kanayama import KanayamaTracker

    return KanayamaTracker.for_env(env)


def _polar_for_env(env: gym.Env):
    from baselines.polar import PolarStabilizer

    return PolarStabilizer.for_env(env)


#: The built-in NMPC policies and the model each predicts with (:class:`baselines.nmpc.NMPC`'s ``model``).
NMPC_MODELS = {"nmpc": "nominal", "nmpc-oracle": "plant"}


def nmpc_policy(name: str, env: gym.Env, solver: str | None = None):
    """The built-in NMPC policy ``name`` (:data:`NMPC_MODELS`, the tuned weights) for ``env``, solved by ``solver``
    (None: the NMPC's default, :data:`baselines.nmpc.DEFAULT_SOLVER`)."""
    from baselines.nmpc import NMPC  # CasADi is an extra: imported only when an NMPC is asked for

    options = {} if solver is None else {"solver": solver}
    return NMPC.for_env(env, model=NMPC_MODELS[name], weights="tuned", **options)


#: name -> (factory env -> policy, tasks it applies to).
BUILTIN_POLICIES: dict[str, tuple[Callable[[gym.Env], Any], tuple[str, ...]]] = {
    "pbc": (pbc_for_env, ("stabilize", "track")),
    "pbc-tuned": (_tuned_pbc_for_env, ("stabilize", "track")),
    "pbc-sd": (_sampled_pbc_for_env, ("stabilize", "track")),
    "pbc-tuned-sd": (_sampled_tuned_pbc_for_env, ("stabilize", "track")),
    "kanayama": (_kanayama_for_env, ("track",)),
    "polar": (_polar_for_env, ("stabilize",)),
    **{name: (functools.partial(nmpc_policy, name), ("stabilize", "track")) for name in NMPC_MODELS},
}


@dataclass(frozen=True)
class Scenario:
    """One episode's start: ``kind`` is ``"paper"`` or ``"random"``; ``initial_state`` None means the env's
    own seeded distribution (``env.reset(seed=seed)``)."""

    name: str
    kind: str
    seed: int
    initial_state: tuple[float, ...] | None = None


def scenario_set(task: str | TaskSpec, episodes: int, seed: int = 0, include_paper: bool = True) -> list[Scenario]:
    """The paper scenario (if ``include_paper``) plus ``episodes`` seeded random initial conditions.

    The random seeds come from ``np.random.SeedSequence(seed)``, so the set depends only on ``seed``.
    """
    spec = _task_spec(task)
    if isinstance(episodes, bool) or int(episodes) != episodes or episodes < 0:
        raise ValueError(f"episodes must be an integer >= 0, got {episodes!r}")
    seeds = np.random.SeedSequence(int(seed)).generate_state(max(int(episodes), 1))[: int(episodes)]
    scenarios = [Scenario("paper", "paper", int(seed), spec.paper_state)] if include_paper else []
    scenarios += [Scenario(f"random-{i}", "random", int(s)) for i, s in enumerate(seeds)]
    if not scenarios:
        raise ValueError("the scenario set is empty: pass episodes >= 1 or include_paper=True")
    return scenarios


def _task_spec(task: str | TaskSpec) -> TaskSpec:
    if isinstance(task, TaskSpec):
        return task
    if task not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")
    return TASKS[task]


def make_policy(policy: Any, env: gym.Env, task: str | None = None):
    """Resolve a policy argument for ``env``: an object with ``predict``, a factory ``env -> policy`` or a
    built-in name (``"pbc"``, ``"kanayama"``, ``"polar"``)."""
    if isinstance(policy, str):
        if policy not in BUILTIN_POLICIES:
            raise ValueError(f"policy name must be one of {sorted(BUILTIN_POLICIES)}, got {policy!r}")
        factory, tasks = BUILTIN_POLICIES[policy]
        if task is not None and task not in tasks:
            raise ValueError(f"policy {policy!r} applies to tasks {list(tasks)}, not {task!r}")
        return factory(env)
    if hasattr(policy, "predict"):
        return policy
    if callable(policy):
        built = policy(env)
        if not hasattr(built, "predict"):
            raise TypeError(f"policy factory returned {type(built).__name__}, which has no predict method")
        return built
    raise TypeError(f"policy must have a predict method, be a factory env -> policy, or a name; got {policy!r}")


def sensed_envs(controller: Any, envs: Any) -> Any:
    """``envs`` (a single env or a native vector env) as ``controller`` must see them: wrapped in
    :mod:`pbc_envs.wrappers` when it reads a robot's sensors (its ``sensors``, a :class:`pbc_envs.Sensors`, e.g. a
    residual agent trained with ``features="sensors"``), else unchanged (the PBC and every baseline)."""
    sensors = getattr(controller, "sensors", None)
    if sensors is None:
        return envs
    if isinstance(envs, gym.vector.VectorEnv):
        return SensedVectorObservation(envs, sensors)
    return SensedObservation(envs, sensors)


#: Per-episode metrics of :func:`evaluate_batch`.
BATCH_METRICS = (
    "rmse_position",
    "rmse_heading",
    "final_position_error",
    "final_heading_error",
    "episode_return",
    "failed",
    "saturation_fraction",
)


def evaluate_batch(
    policy: Any,
    task: str | TaskSpec,
    seeds: Sequence[int],
    env_kwargs: dict[str, Any] | None = None,
    deterministic: bool = True,
) -> dict[str, NDArray]:
    """One episode from each seeded start, all in one native vector env: the fast path of the metrics above.

    Env ``i`` is the single env reset with ``seed=seeds[i]`` (the vector env's documented equivalence), so the
    numbers equal :func:`evaluate`'s on ``scenarios=[Scenario(..., "random", seed)]`` (tested); one batched
    ``predict`` per step. Returns arrays of shape ``(len(seeds),)`` for each of :data:`BATCH_METRICS`.
    """
    spec = _task_spec(task)
    seeds = [int(seed) for seed in seeds]
    envs = gym.make_vec(
        spec.env_id,
        num_envs=len(seeds),
        vectorization_mode="vector_entry_point",
        **{**spec.env_kwargs, **(env_kwargs or {})},
    )
    try:
        controller = make_policy(policy, envs, spec.name)
        envs = sensed_envs(controller, envs)
        observations, info = envs.reset(seed=seeds)
        n = len(seeds)
        # Every row runs one episode; the logs of row i are its episode up to steps[i] (it is masked after that).
        position, heading, actions_log = [info[spec.error_key]], [info["heading_error"]], []
        returns, steps = np.zeros(n), np.zeros(n, dtype=np.int64)
        alive, failed = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
        state, episode_start = None, np.ones(n, dtype=bool)
        while alive.any():
            actions, state = controller.predict(
                observations, state=state, episode_start=episode_start, deterministic=deterministic
            )
            actions = np.asarray(actions, dtype=np.float32)
            episode_start = np.zeros(n, dtype=bool)
            actions_log.append(actions)
            observations, rewards, terminated, truncated, info = envs.step(actions)
            returns += np.where(alive, rewards, 0.0)
            steps += alive
            failed |= alive & terminated
            position.append(info[spec.error_key])
            heading.append(info["heading_error"])
            alive &= ~(terminated | truncated)
    finally:
        envs.close()
    position, heading, actions_log = np.asarray(position), np.asarray(heading), np.asarray(actions_log)
    episodes = [slice(0, k + 1) for k in steps]  # the samples t_0 … t_k of each row's episode
    return {
        "rmse_position": np.array([rmse(position[e, i]) for i, e in enumerate(episodes)]),
        "rmse_heading": np.array([rmse(heading[e, i]) for i, e in enumerate(episodes)]),
        "final_position_error": position[steps, np.arange(n)],
        "final_heading_error": np.abs(heading[steps, np.arange(n)]),
        "episode_return": returns,
        "failed": failed,
        "saturation_fraction": np.array([saturation_fraction(actions_log[:k, i]) for i, k in enumerate(steps)]),
    }


def _storage_callable(policy: Any, observation: NDArray) -> Callable[[NDArray], NDArray] | None:
    """A batched Ĥ evaluator if the policy has a working ``storage_function``, else None."""
    function = getattr(policy, "storage_function", None)
    if function is None:
        return None
    try:
        np.asarray(function(observation), dtype=np.float64)
    except NotImplementedError:
        return None
    return lambda batch: np.atleast_1d(np.asarray(function(batch), dtype=np.float64))


# --------------------------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------------------------


@dataclass
class Trajectory:
    """Sampled rollout: ``times`` (K,), ``states`` (K, 5), ``targets`` (K, 3), ``position_error`` (K,),
    ``heading_error`` (K,), ``actions`` (K−1, 2), ``inputs`` (K−1, 2) (N, N·m), ``rewards`` (K−1,),
    ``storage`` (K,) or None. K = steps + 1."""

    task: str
    policy: str
    scenario: str
    times: NDArray[np.float64]
    states: NDArray[np.float64]
    targets: NDArray[np.float64]
    position_error: NDArray[np.float64]
    heading_error: NDArray[np.float64]
    actions: NDArray[np.float64]
    inputs: NDArray[np.float64]
    rewards: NDArray[np.float64]
    storage: NDArray[np.float64] | None


@dataclass
class EpisodeRecord:
    """Per-episode metrics (see the module docstring for definitions and units)."""

    task: str
    policy: str
    scenario: str
    kind: str
    seed: int
    initial_state: list[float]
    steps: int
    duration_s: float
    failure: str
    rmse_position: float
    rmse_heading: float
    final_position_error: float
    final_heading_error: float
    settling_time: float
    control_effort: float
    saturation_fraction: float
    episode_return: float
    storage_max_rise: float
    storage_rises: float
    wall_time_s: float

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: Units of the metrics, for tables.
METRIC_UNITS = {
    "rmse_position": "m",
    "rmse_heading": "rad",
    "final_position_error": "m",
    "final_heading_error": "rad",
    "settling_time": "s",
    "control_effort": "N²·s",
    "saturation_fraction": "",
    "episode_return": "",
    "storage_max_rise": "",
    "storage_rises": "steps",
    "wall_time_s": "s",
}


@dataclass
class EvaluationResult:
    """What :func:`evaluate` returns: episode records, trajectories and the aggregate rows."""

    records: list[EpisodeRecord]
    trajectories: list[Trajectory]
    summary: list[dict[str, Any]]


def aggregate(records: Iterable[EpisodeRecord]) -> list[dict[str, Any]]:
    """One row per (task, policy, scenario kind): means of the metrics over its episodes.

    ``settled`` is the fraction of episodes with a finite settling time, ``settling_time`` the median over those
    (NaN if none settled), ``failures`` the number of terminated episodes.
    """
    groups: dict[tuple[str, str, str], list[EpisodeRecord]] = {}
    for record in records:
        groups.setdefault((record.task, record.policy, record.kind), []).append(record)
    rows = []
    for (task, policy, kind), group in groups.items():
        row: dict[str, Any] = {"task": task, "policy": policy, "scenarios": kind, "episodes": len(group)}
        for metric in METRIC_UNITS:
            values = np.array([getattr(r, metric) for r in group], dtype=np.float64)
            if metric == "settling_time":
                finite = values[np.isfinite(values)]
                row["settled"] = float(finite.size / values.size)
                row[metric] = float(np.median(finite)) if finite.size else math.nan
            elif np.all(np.isnan(values)):
                row[metric] = math.nan
            else:
                row[metric] = float(np.nanmean(values))
        row["failures"] = sum(r.failure != "" for r in group)
        rows.append(row)
    return rows


# --------------------------------------------------------------------------------------------------------------
# Rollouts
# --------------------------------------------------------------------------------------------------------------


def _failure(info: dict[str, Any]) -> str:
    return next((flag for flag in ("diverged", "out_of_arena", "speed_limit") if info.get(flag)), "")


def evaluate(
    policy: Any,
    task: str | TaskSpec,
    *,
    episodes: int = 5,
    seed: int = 0,
    scenarios: Sequence[Scenario] | None = None,
    include_paper: bool = True,
    policy_name: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    max_steps: int | None = None,
    position_tolerance: float = 0.05,
    heading_tolerance: float = 0.05,
    storage_tolerance: float = 1e-6,
    deterministic: bool = True,
    progress: Callable[[int], None] | None = None,
) -> EvaluationResult:
    """Roll ``policy`` out on ``task``'s scenarios and compute the metrics.

    Args:
        policy: An object with SB3's ``predict``, a factory ``env -> policy``, or a built-in name.
        task: A name in :data:`TASKS` or a :class:`TaskSpec`.
        episodes: Number of seeded random initial conditions (besides the paper scenario).
        seed: Seed of the scenario set.
        scenarios: Explicit scenarios (overrides ``episodes``, ``seed``, ``include_paper``).
        include_paper: Include the paper scenario.
        policy_name: Label in the records (default: the name, or the policy's class name).
        env_kwargs: Extra ``gym.make`` keyword arguments (e.g. ``damping``, ``params``).
        max_steps: Episode length in steps (default: the env's ``episode_seconds``, 60 s).
        position_tolerance: Settling band on the position error (m), > 0.
        heading_tolerance: Settling band on |wrap(θ − θ_d)| (rad), > 0.
        storage_tolerance: Relative tolerance of a storage rise, ≥ 0.
        deterministic: Passed to ``predict``.
        progress: Called with the number of environment steps taken, after each batched step.

    Returns:
        :class:`EvaluationResult` with one record and trajectory per scenario and the aggregate rows.
    """
    spec = _task_spec(task)
    for value, name in ((position_tolerance, "position_tolerance"), (heading_tolerance, "heading_tolerance")):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if not (math.isfinite(storage_tolerance) and storage_tolerance >= 0):
        raise ValueError(f"storage_tolerance must be a finite number >= 0, got {storage_tolerance!r}")
    if scenarios is None:
        scenarios = scenario_set(spec, episodes, seed, include_paper)
    if not scenarios:
        raise ValueError("scenarios must not be empty")
    kwargs = {**spec.env_kwargs, **(env_kwargs or {})}
    if max_steps is not None:
        if isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1:
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        # The envs end their episodes at episode_seconds themselves: stretch it to the asked number of steps.
        probe = gym.make(spec.env_id, **kwargs)
        kwargs["episode_seconds"] = int(max_steps) * float(probe.unwrapped.dt)
        probe.close()
    envs = [gym.make(spec.env_id, **kwargs)]
    shared = getattr(envs[0].unwrapped, "reference", None)
    if shared is not None and not hasattr(kwargs.get("reference"), "path"):
        kwargs["reference"] = shared  # the same trajectory; built (integrated) once for all scenarios
    envs += [gym.make(spec.env_id, **kwargs) for _ in scenarios[1:]]
    try:
        return _rollout(
            policy,
            spec,
            envs,
            list(scenarios),
            policy_name,
            (position_tolerance, heading_tolerance),
            storage_tolerance,
            deterministic,
            progress,
        )
    finally:
        for env in envs:
            env.close()


def _rollout(policy, spec, envs, scenarios, policy_name, tolerances, storage_tolerance, deterministic, progress):
    start = time.perf_counter()
    controller = make_policy(policy, envs[0], spec.name)
    envs = [sensed_envs(controller, env) for env in envs]
    if hasattr(controller, "bind_plants"):  # an oracle reads each row's true plant from its own env
        controller.bind_plants(envs)
    name = policy_name or (policy if isinstance(policy, str) else type(controller).__name__)
    base = envs[0].unwrapped
    dt, limits = float(base.dt), np.asarray(base.action_limits, dtype=np.float64)

    n = len(envs)
    observations, logs = [], []
    for env, scenario in zip(envs, scenarios, strict=True):
        options = None if scenario.initial_state is None else {"state": list(scenario.initial_state)}
        obs, info = env.reset(seed=scenario.seed, options=options)
        observations.append(obs)
        logs.append({"obs": [], "info": [info], "actions": [], "rewards": [], "failure": ""})
        logs[-1]["obs"].append(obs)
    obs_batch = np.stack(observations)
    storage_fn = _storage_callable(controller, obs_batch)
    active = np.ones(n, dtype=bool)
    recurrent_state = None
    episode_start = np.ones(n, dtype=bool)
    while active.any():
        actions, recurrent_state = controller.predict(
            obs_batch, state=recurrent_state, episode_start=episode_start, deterministic=deterministic
        )
        actions = np.asarray(actions, dtype=np.float64).reshape(n, -1)
        episode_start = np.zeros(n, dtype=bool)
        stepped = np.flatnonzero(active)
        for i in stepped:
            obs, reward, terminated, truncated, info = envs[i].step(actions[i].astype(np.float32))
            log = logs[i]
            log["obs"].append(obs)
            log["info"].append(info)
            log["actions"].append(actions[i])
            log["rewards"].append(float(reward))
            obs_batch[i] = obs
            if terminated or truncated:
                active[i] = False
                log["failure"] = _failure(info) if terminated else ""
        if progress is not None:
            progress(len(stepped))
    wall = (time.perf_counter() - start) / n

    records, trajectories = [], []
    for scenario, log in zip(scenarios, logs, strict=True):
        trajectory = _trajectory(spec, name, scenario, log, dt, limits, storage_fn)
        trajectories.append(trajectory)
        records.append(_record(spec, name, scenario, log, trajectory, dt, tolerances, storage_tolerance, wall))
    return EvaluationResult(records, trajectories, aggregate(records))


def _trajectory(spec, name, scenario, log, dt, limits, storage_fn) -> Trajectory:
    infos = log["info"]
    states = np.array([info["state"] for info in infos], dtype=np.float64)
    if spec.target_key is None:
        targets = np.zeros((len(infos), 3))
    else:
        targets = np.array([info[spec.target_key] for info in infos], dtype=np.float64)
    actions = np.array(log["actions"], dtype=np.float64).reshape(-1, 2)
    clipped = np.clip(actions, -1.0, 1.0)
    storage = None
    if storage_fn is not None:
        storage = storage_fn(np.asarray(log["obs"], dtype=np.float64))
    return Trajectory(
        task=spec.name,
        policy=name,
        scenario=scenario.name,
        times=dt * np.arange(len(infos), dtype=np.float64),
        states=states,
        targets=targets,
        position_error=np.array([info[spec.error_key] for info in infos], dtype=np.float64),
        heading_error=np.abs(wrap_angle(states[:, 2] - targets[:, 2])),
        actions=actions,
        inputs=clipped * limits,
        rewards=np.asarray(log["rewards"], dtype=np.float64),
        storage=storage,
    )


def _record(spec, name, scenario, log, trajectory: Trajectory, dt, tolerances, storage_tolerance, wall):
    position_tolerance, heading_tolerance = tolerances
    normalized = np.stack(
        [trajectory.position_error / position_tolerance, trajectory.heading_error / heading_tolerance], axis=-1
    )
    if trajectory.storage is None:
        max_rise, rises = math.nan, math.nan
    else:
        max_rise, rises = storage_rises(trajectory.storage, storage_tolerance)
    steps = len(log["actions"])
    return EpisodeRecord(
        task=spec.name,
        policy=name,
        scenario=scenario.name,
        kind=scenario.kind,
        seed=scenario.seed,
        initial_state=[float(v) for v in trajectory.states[0]],
        steps=steps,
        duration_s=steps * dt,
        failure=log["failure"],
        rmse_position=rmse(trajectory.position_error),
        rmse_heading=rmse(trajectory.heading_error),
        final_position_error=float(trajectory.position_error[-1]),
        final_heading_error=float(trajectory.heading_error[-1]),
        settling_time=settling_time(trajectory.times, normalized, 1.0),
        control_effort=control_effort(trajectory.inputs, dt),
        saturation_fraction=saturation_fraction(trajectory.actions),
        episode_return=float(np.sum(trajectory.rewards)),
        storage_max_rise=max_rise,
        storage_rises=float(rises),
        wall_time_s=wall,
    )
