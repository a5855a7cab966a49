"""Observation, reward and termination of the robot tasks, as pure functions on batched arrays.

The single-robot envs, their native vector versions and the formation env call these functions, so
every equation of a task is written once. Shapes: a leading batch axis ``N`` everywhere.

The equations live in element-wise helpers (``*_components``, ``*_features``) that take arrays or scalars.
The public batched functions call them on NumPy arrays; :func:`transition`, :func:`observe_stabilize` and
:func:`observe_track` call them from numba-compiled row loops when numba is importable (the envs' hot path)
and fall back to the NumPy functions otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs import validation
from pbc_envs.dynamics import (
    ACTION_DIM,
    NUMBA_ENABLED,
    STATE_DIM,
    jitable,
    kinetic_energy,
    maybe_njit,
    rk4_components,
    select,
)

__all__ = [
    "STABILIZE_OBS_DIM",
    "TRACK_OBS_DIM",
    "stabilize_observation",
    "track_observation",
    "split_stabilize_observation",
    "split_track_observation",
    "wrap_angle",
    "pose_cost",
    "task_reward",
    "failure_flags",
    "failure_charge",
    "track_observation_bounds",
    "validate_action",
    "validate_state",
    "positive_pair",
    "TRANSITION_COEFFICIENTS",
    "pose_cost_components",
    "reward_components",
    "failure_components",
    "transition_components",
    "stabilize_features",
    "track_features",
    "transition",
    "observe_stabilize",
    "observe_track",
]

STABILIZE_OBS_DIM = 8
TRACK_OBS_DIM = 20


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to (−π, π]."""
    angle = np.asarray(angle, dtype=np.float64)
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)  # = −(mod(−θ + π, 2π) − π) exactly, in three operations


def stabilize_observation(state: ArrayLike, time: ArrayLike, phase_frequency: float) -> NDArray[np.float32]:
    """``[x, y, cos θ, sin θ, v, ω, sin(w t), cos(w t)]`` for states (N, 5) and times (N,)."""
    state = np.asarray(state, dtype=np.float64)
    phase = phase_frequency * np.asarray(time, dtype=np.float64)
    features = stabilize_features(state[..., 0], state[..., 1], state[..., 2], state[..., 3], state[..., 4], phase)
    return np.stack(np.broadcast_arrays(*features), axis=-1).astype(np.float32)


@jitable
def stabilize_features(x: Any, y: Any, theta: Any, v: Any, omega: Any, phase: Any) -> tuple:
    """The 8 stabilization observation entries (element-wise), ``phase = w t``."""
    return (x, y, np.cos(theta), np.sin(theta), v, omega, np.sin(phase), np.cos(phase))


def split_stabilize_observation(observation: ArrayLike):
    """Inverse of :func:`stabilize_observation`: ``(q, nu, sin wt, cos wt)``; θ is recovered in (−π, π]."""
    obs = np.asarray(observation, dtype=np.float64)
    theta = np.arctan2(obs[..., 3], obs[..., 2])
    q = np.stack([obs[..., 0], obs[..., 1], theta], axis=-1)
    return q, obs[..., 4:6], obs[..., 6], obs[..., 7]


def track_observation(
    state: ArrayLike, reference_pose: ArrayLike, reference_velocity: ArrayLike, reference_acceleration: ArrayLike
) -> NDArray[np.float32]:
    """``[x, y, cos θ, sin θ, v, ω, x_d, y_d, cos θ_d, sin θ_d, v_d, ω_d, v̇_d, ω̇_d, e_x, e_y, sin e_θ, cos e_θ,
    v − v_d, ω − ω_d]`` (N, 20), ``[e_x, e_y] = R(θ_d)ᵀ(p − p_d)``, ``e_θ = θ − θ_d`` (:func:`track_features`)."""
    state = np.asarray(state, dtype=np.float64)
    batch = state.shape[:-1]
    ref = np.broadcast_to(np.asarray(reference_pose, dtype=np.float64), batch + (3,))
    velocity = np.broadcast_to(np.asarray(reference_velocity, dtype=np.float64), batch + (2,))
    acceleration = np.broadcast_to(np.asarray(reference_acceleration, dtype=np.float64), batch + (2,))
    features = track_features(
        state[..., 0],
        state[..., 1],
        state[..., 2],
        state[..., 3],
        state[..., 4],
        ref[..., 0],
        ref[..., 1],
        ref[..., 2],
        velocity[..., 0],
        velocity[..., 1],
        acceleration[..., 0],
        acceleration[..., 1],
    )
    return np.stack(features, axis=-1).astype(np.float32)


@jitable
def track_features(
    x: Any,
    y: Any,
    theta: Any,
    v: Any,
    omega: Any,
    x_d: Any,
    y_d: Any,
    theta_d: Any,
    v_d: Any,
    omega_d: Any,
    v_dot_d: Any,
    omega_dot_d: Any,
) -> tuple:
    """The 20 tracking observation entries (element-wise).

    Columns 14–19 are what a learner needs and the PBC does not read: the position error in the reference frame
    ``[e_x, e_y] = R(θ_d)ᵀ(p − p_d)`` (along / across the reference heading), the heading error as
    ``sin e_θ, cos e_θ`` (smooth on the circle) and the velocity error ``ν − ν_d``.
    """
    cos, sin, cos_d, sin_d = np.cos(theta), np.sin(theta), np.cos(theta_d), np.sin(theta_d)
    dx, dy = x - x_d, y - y_d
    return (
        x,
        y,
        cos,
        sin,
        v,
        omega,
        x_d,
        y_d,
        cos_d,
        sin_d,
        v_d,
        omega_d,
        v_dot_d,
        omega_dot_d,
        cos_d * dx + sin_d * dy,
        cos_d * dy - sin_d * dx,
        sin * cos_d - cos * sin_d,
        cos * cos_d + sin * sin_d,
        v - v_d,
        omega - omega_d,
    )


def track_observation_bounds(
    arena_size: float, velocity_limits: Sequence[float], dt: float
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """``(low, high)`` of the 20 tracking observation entries (the spaces table of ``DiffDriveTrack-v1``).

    Positions ± arena, reference accelerations ± velocity limits / dt, the reference-frame position error
    ± 3 arena (two points of the arena are at most 2√2 arena apart), the velocity error ± 2 velocity limits.
    """
    v_max, omega_max = velocity_limits
    size = arena_size
    high = np.array(
        [size, size, 1.0, 1.0, v_max, omega_max]
        + [size, size, 1.0, 1.0, v_max, omega_max, v_max / dt, omega_max / dt]
        + [3 * size, 3 * size, 1.0, 1.0, 2 * v_max, 2 * omega_max],
        dtype=np.float32,
    )
    return -high, high


def split_track_observation(observation: ArrayLike):
    """Inverse of :func:`track_observation` (columns 0–13): ``(q, nu, q_d, nu_d, nu_dot_d)``, angles in (−π, π]."""
    obs = np.asarray(observation, dtype=np.float64)
    q = np.stack([obs[..., 0], obs[..., 1], np.arctan2(obs[..., 3], obs[..., 2])], axis=-1)
    q_d = np.stack([obs[..., 6], obs[..., 7], np.arctan2(obs[..., 9], obs[..., 8])], axis=-1)
    return q, obs[..., 4:6], q_d, obs[..., 10:12], obs[..., 12:14]


def pose_cost(state: ArrayLike, target_pose: ArrayLike, heading_weight: float = 1.0) -> NDArray[np.float64]:
    """``|p − p_d|² + 2 w_θ (1 − cos(θ − θ_d))`` (m²): the squared pose error, 2π-periodic in heading."""
    state = np.asarray(state, dtype=np.float64)
    target = np.asarray(target_pose, dtype=np.float64)
    return pose_cost_components(
        state[..., 0] - target[..., 0], state[..., 1] - target[..., 1], state[..., 2] - target[..., 2], heading_weight
    )


@jitable
def pose_cost_components(dx: Any, dy: Any, heading_error: Any, heading_weight: Any) -> Any:
    """``dx² + dy² + 2 w_θ (1 − cos e_θ)``, element-wise."""
    return dx * dx + dy * dy + 2.0 * heading_weight * (1.0 - np.cos(heading_error))


def task_reward(
    state: ArrayLike,
    target_pose: ArrayLike,
    action: ArrayLike,
    heading_weight: float,
    effort_weight: float,
    cost_bound: float,
) -> NDArray[np.float64]:
    """``r = −b tanh(c / b)``, ``c = |p − p_d|² + 2 w_θ(1 − cos e_θ) + w_u |a|²`` with ``a`` the normalized action in
    [−1, 1]² and ``b = cost_bound``: the step cost c, saturated smoothly at b (≈ c for c ≪ b, never below −b)."""
    state = np.asarray(state, dtype=np.float64)
    target = np.asarray(target_pose, dtype=np.float64)
    action = np.asarray(action, dtype=np.float64)
    return reward_components(
        state[..., 0],
        state[..., 1],
        state[..., 2],
        target[..., 0],
        target[..., 1],
        target[..., 2],
        action[..., 0],
        action[..., 1],
        heading_weight,
        effort_weight,
        cost_bound,
    )


@jitable
def reward_components(
    x: Any,
    y: Any,
    theta: Any,
    target_x: Any,
    target_y: Any,
    target_theta: Any,
    a0: Any,
    a1: Any,
    heading_weight: Any,
    effort_weight: Any,
    cost_bound: Any,
) -> Any:
    """The task reward of :func:`task_reward`, element-wise."""
    cost = pose_cost_components(x - target_x, y - target_y, theta - target_theta, heading_weight)
    cost = cost + effort_weight * (a0 * a0 + a1 * a1)
    return -cost_bound * np.tanh(cost / cost_bound)


def failure_charge(terminated: ArrayLike, steps: ArrayLike, horizon: int, cost_bound: float) -> NDArray[np.float64]:
    """What a terminating failure costs on top of its step: ``b · (horizon − k)`` for a failure at step ``k``.

    Every step a surviving robot could still have lived costs at most ``b`` (the reward's bound), so charging
    the remaining ``horizon − k`` steps at ``b`` makes a failure never worth more than surviving to the end,
    undiscounted and at any discount γ ≤ 1 (the lump sum ``γᵏ b (H − k)`` bounds ``Σ_{j>k} γʲ b``).

    Args:
        terminated: (N,) bool, the robots whose failure ended the episode at this step.
        steps: (N,) step counts *after* the step. horizon: steps of a full episode. cost_bound: b > 0.

    Returns:
        (N,) float64, the charge (≥ 0) to subtract from the step's reward.
    """
    remaining = np.maximum(horizon - np.asarray(steps), 0)
    return np.where(terminated, cost_bound * remaining, 0.0)


#: Largest state component magnitude that is not ``diverged`` (squares and products of such stay finite).
DIVERGENCE_BOUND = 1e100


def failure_flags(
    state: ArrayLike, arena_size: float, velocity_limits: Sequence[float]
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """Return ``(diverged, out_of_arena, speed_limit)`` per robot.

    ``diverged``: a non-finite state (or one beyond :data:`DIVERGENCE_BOUND`);
    ``out_of_arena``: ``max(|x|, |y|) > arena_size``;
    ``speed_limit``: ``|v| > v_max`` or ``|ω| > ω_max``.
    """
    state = np.asarray(state, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return failure_components(
            state[..., 0],
            state[..., 1],
            state[..., 2],
            state[..., 3],
            state[..., 4],
            arena_size,
            velocity_limits[0],
            velocity_limits[1],
        )


@jitable
def failure_components(
    x: Any, y: Any, theta: Any, v: Any, omega: Any, arena_size: Any, v_max: Any, omega_max: Any
) -> tuple[Any, Any, Any]:
    """``(diverged, out_of_arena, speed_limit)`` of :func:`failure_flags`, element-wise.

    A component beyond :data:`DIVERGENCE_BOUND` in magnitude counts as diverged, as a NaN or inf one does (its
    square, in the reward and the energy, would overflow).
    """
    bound = DIVERGENCE_BOUND
    finite = (np.abs(x) < bound) & (np.abs(y) < bound) & (np.abs(theta) < bound) & (np.abs(v) < bound)
    finite = finite & (np.abs(omega) < bound)
    out_of_arena = finite & ((np.abs(x) > arena_size) | (np.abs(y) > arena_size))
    speed_limit = finite & ((np.abs(v) > v_max) | (np.abs(omega) > omega_max))
    return np.logical_not(finite), out_of_arena, speed_limit


def validate_action(action: ArrayLike, batch_shape: tuple[int, ...] = (), name: str = "action") -> NDArray[np.float64]:
    """Check an action (or a batch) is real, finite, with shape ``batch_shape + (2,)``; clip it to [−1, 1].

    ``TypeError`` for strings, bools, complex numbers or objects; ``ValueError`` for a wrong shape or NaN/inf.
    """
    expected = batch_shape + (ACTION_DIM,)
    array = validation.real_array(action, name, f"shape {expected}")
    if array.shape != expected:
        raise ValueError(f"{name} must have shape {expected}, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite (no NaN or inf), got {array!r}")
    return np.minimum(np.maximum(array, -1.0), 1.0)  # = np.clip on finite values, with less call overhead


def validate_state(
    state: ArrayLike,
    name: str = "state",
    arena_size: float = math.inf,
    velocity_limits: Sequence[float] | None = None,
    max_heading: float = math.inf,
) -> NDArray[np.float64]:
    """Check a user-given initial state ``[x, y, θ, v, ω]``: shape (5,), real, finite, inside the arena,
    ``|θ| <= max_heading`` and, with ``velocity_limits``, ``|v| <= v_max`` and ``|ω| <= ω_max``."""
    array = validation.real_array(state, name, "shape (5,) = [x, y, theta, v, omega]")
    if array.shape != (STATE_DIM,):
        raise ValueError(f"{name} must have shape (5,) = [x, y, theta, v, omega], got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array!r}")
    if np.max(np.abs(array[:2])) > arena_size:
        raise ValueError(f"{name} position must lie in the arena |x|, |y| <= {arena_size}, got {array[:2]!r}")
    if abs(array[2]) > max_heading:
        raise ValueError(f"{name} heading must satisfy |theta| <= {max_heading:g} rad, got {array[2]!r}")
    if velocity_limits is not None and (abs(array[3]) > velocity_limits[0] or abs(array[4]) > velocity_limits[1]):
        raise ValueError(
            f"{name} velocities must satisfy |v| <= {velocity_limits[0]:g} m/s and |omega| <= "
            f"{velocity_limits[1]:g} rad/s (velocity_limits), got {array[3:]!r}"
        )
    return array


def positive_pair(value: ArrayLike, name: str, unit: str, maximum: float | None = None) -> tuple[float, float]:
    """Validate a pair of finite positive numbers (a scalar applies to both), each at most ``maximum``, and return
    it as floats."""
    array = validation.real_array(value, name, f"a number or two numbers > 0 ({unit})")
    if array.shape not in ((), (2,)):
        raise ValueError(f"{name} must be a number or two numbers > 0 ({unit}), got shape {array.shape}")
    array = np.broadcast_to(array, (2,))
    bound = "> 0" if maximum is None else f"in (0, {maximum:g}]"
    if not np.all(np.isfinite(array)) or np.any(array <= 0.0) or (maximum is not None and np.any(array > maximum)):
        raise ValueError(f"{name} must be two finite numbers {bound} ({unit}), got {value!r}")
    return float(array[0]), float(array[1])


#: Layout of the ``coefficients`` vector that :func:`transition` takes (built by ``RobotTaskConfig``).
TRANSITION_COEFFICIENTS = (
    "u1_max",
    "u2_max",
    "d",
    "mass_tilde",
    "inertia_tilde",
    "md",
    "b_v",
    "b_omega",
    "arena_size",
    "v_max",
    "omega_max",
    "heading_weight",
    "effort_weight",
    "cost_bound",
)


@jitable
def transition_components(
    x: Any,
    y: Any,
    theta: Any,
    v: Any,
    omega: Any,
    a0: Any,
    a1: Any,
    commanded0: Any,
    commanded1: Any,
    target_x: Any,
    target_y: Any,
    target_theta: Any,
    coefficients: Any,
    h: float,
    substeps: int,
) -> tuple:
    """One control period of a robot task, element-wise: physics, failure flags, reward.

    The applied normalized action ``a`` is clipped to [−1, 1] and scaled by the action limits (the commanded one,
    which differs under a control delay, enters the effort term, also clipped); the plant is integrated
    with RK4 (:func:`pbc_envs.dynamics.rk4_components`); a diverged (non-finite) state is replaced by the last
    finite one; the bounded reward (:func:`reward_components`) is evaluated at the new state against the target
    pose. The charge of a terminating failure depends on the step count: :func:`failure_charge`, added by the env.

    Returns:
        ``(x, y, θ, v, ω, reward, terminated, diverged, out_of_arena, speed_limit, energy)``.
    """
    c = coefficients
    a0 = np.minimum(np.maximum(a0, -1.0), 1.0)
    a1 = np.minimum(np.maximum(a1, -1.0), 1.0)
    commanded0 = np.minimum(np.maximum(commanded0, -1.0), 1.0)
    commanded1 = np.minimum(np.maximum(commanded1, -1.0), 1.0)
    nx, ny, ntheta, nv, nomega = rk4_components(
        x, y, theta, v, omega, a0 * c[0], a1 * c[1], c[2], c[3], c[4], c[5], c[6], c[7], h, substeps
    )
    diverged, out_of_arena, speed_limit = failure_components(nx, ny, ntheta, nv, nomega, c[8], c[9], c[10])
    # A diverged state is never shown: the episode ends on the last finite state.
    nx = select(diverged, x, nx)
    ny = select(diverged, y, ny)
    ntheta = select(diverged, theta, ntheta)
    nv = select(diverged, v, nv)
    nomega = select(diverged, omega, nomega)
    terminated = diverged | out_of_arena | speed_limit
    reward = reward_components(
        nx, ny, ntheta, target_x, target_y, target_theta, commanded0, commanded1, c[11], c[12], c[13]
    )
    energy = kinetic_energy(nv, nomega, c[3], c[4])
    return nx, ny, ntheta, nv, nomega, reward, terminated, diverged, out_of_arena, speed_limit, energy


def transition(
    states: NDArray[np.float64],
    actions: NDArray,
    commanded_actions: NDArray,
    targets: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    h: float,
    substeps: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], NDArray[np.float64]]:
    """Batched :func:`transition_components` (the envs' step): one compiled row loop when numba is available.

    Args:
        states: (N, 5) float64. actions: (N, 2) finite normalized actions applied to the plant (clipped here).
        commanded_actions: (N, 2) the actions the agent commanded, for the effort term (= ``actions`` without
            a control delay).
        targets: (N, 3) target poses at the new time.
        coefficients: (14,) or per-robot (N, 14), layout :data:`TRANSITION_COEFFICIENTS`.
        h: RK4 step (s). substeps: RK4 steps per control period.

    Returns:
        ``(new_states (N, 5), rewards (N,), flags (N, 4) bool, energies (N,))`` with flag columns
        ``[terminated, diverged, out_of_arena, speed_limit]`` and energies the plant H at the new states.
    """
    n = states.shape[0]
    if coefficients.ndim == 1:  # one plant for every robot (cheaper than broadcast_to at N = 1)
        coefficients = coefficients[None]
    if NUMBA_ENABLED:
        new_states = np.empty((n, STATE_DIM))
        rewards = np.empty(n)
        flags = np.empty((n, 4), dtype=np.bool_)
        energies = np.empty(n)
        _transition_rows(
            states, actions, commanded_actions, targets, coefficients, h, substeps, new_states, rewards, flags, energies
        )
        return new_states, rewards, flags, energies
    actions = np.asarray(actions, dtype=np.float64)
    commanded_actions = np.asarray(commanded_actions, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        out = transition_components(
            states[:, 0],
            states[:, 1],
            states[:, 2],
            states[:, 3],
            states[:, 4],
            actions[:, 0],
            actions[:, 1],
            commanded_actions[:, 0],
            commanded_actions[:, 1],
            targets[:, 0],
            targets[:, 1],
            targets[:, 2],
            coefficients.T,
            h,
            substeps,
        )
    return np.stack(out[:5], axis=-1), out[5], np.stack(out[6:10], axis=-1), out[10]


@maybe_njit
def _transition_rows(
    states, actions, commanded, targets, coefficients, h, substeps, new_states, rewards, flags, energies
):  # pragma: no cover - compiled
    # One plant for every robot: its coefficient row is taken once (an array view per robot costs reference
    # counting, about as much as the physics).
    shared = coefficients.shape[0] == 1
    plant = coefficients[0]
    for row in range(states.shape[0]):
        if not shared:
            plant = coefficients[row]
        out = transition_components(
            states[row, 0],
            states[row, 1],
            states[row, 2],
            states[row, 3],
            states[row, 4],
            np.float64(actions[row, 0]),
            np.float64(actions[row, 1]),
            np.float64(commanded[row, 0]),
            np.float64(commanded[row, 1]),
            targets[row, 0],
            targets[row, 1],
            targets[row, 2],
            plant,
            h,
            substeps,
        )
        new_states[row, 0] = out[0]
        new_states[row, 1] = out[1]
        new_states[row, 2] = out[2]
        new_states[row, 3] = out[3]
        new_states[row, 4] = out[4]
        rewards[row] = out[5]
        flags[row, 0] = out[6]
        flags[row, 1] = out[7]
        flags[row, 2] = out[8]
        flags[row, 3] = out[9]
        energies[row] = out[10]


def observe_stabilize(
    states: NDArray[np.float64], times: NDArray[np.float64], phase_frequency: float, low: NDArray, high: NDArray
) -> NDArray[np.float32]:
    """:func:`stabilize_observation` of (N, 5) states at times (N,), clipped to ``[low, high]`` (float32)."""
    if NUMBA_ENABLED:
        out = np.empty((states.shape[0], STABILIZE_OBS_DIM), dtype=np.float32)
        _stabilize_observation_rows(states, times, phase_frequency, low, high, out)
        return out
    return np.clip(stabilize_observation(states, times, phase_frequency), low, high)


def observe_track(
    states: NDArray[np.float64],
    reference_pose: NDArray[np.float64],
    reference_velocity: NDArray[np.float64],
    reference_acceleration: NDArray[np.float64],
    low: NDArray,
    high: NDArray,
) -> NDArray[np.float32]:
    """:func:`track_observation` of (N, 5) states against (N, ·) reference rows, clipped to ``[low, high]``."""
    if NUMBA_ENABLED:
        out = np.empty((states.shape[0], TRACK_OBS_DIM), dtype=np.float32)
        _track_observation_rows(states, reference_pose, reference_velocity, reference_acceleration, low, high, out)
        return out
    observation = track_observation(states, reference_pose, reference_velocity, reference_acceleration)
    return np.clip(observation, low, high)


@maybe_njit
def _stabilize_observation_rows(states, times, phase_frequency, low, high, out):  # pragma: no cover - compiled
    for row in range(states.shape[0]):
        features = stabilize_features(
            states[row, 0], states[row, 1], states[row, 2], states[row, 3], states[row, 4], phase_frequency * times[row]
        )
        for column in range(STABILIZE_OBS_DIM):
            out[row, column] = min(max(np.float32(features[column]), low[column]), high[column])


@maybe_njit
def _track_observation_rows(states, pose, velocity, acceleration, low, high, out):  # pragma: no cover - compiled
    for row in range(states.shape[0]):
        features = track_features(
            states[row, 0],
            states[row, 1],
            states[row, 2],
            states[row, 3],
            states[row, 4],
            pose[row, 0],
            pose[row, 1],
            pose[row, 2],
            velocity[row, 0],
            velocity[row, 1],
            acceleration[row, 0],
            acceleration[row, 1],
        )
        for column in range(TRACK_OBS_DIM):
            out[row, column] = min(max(np.float32(features[column]), low[column]), high[column])
