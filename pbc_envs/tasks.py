"""Observation, reward and termination of the robot tasks, as pure functions on batched arrays.

The single-robot envs, their native vector versions and the formation env call these functions, so
every equation of a task is written once. Shapes: a leading batch axis ``N`` everywhere.

The equations live in element-wise helpers (``*_components``, ``*_features``) that take arrays or scalars.
The public batched functions call them on NumPy arrays; the envs' fused step (the private
``pbc_envs._kernels``) calls the same helpers from numba-compiled row loops. The task objects that put them
together (observation bounds, initial states, perturbations, one step) are in :mod:`pbc_envs.robot_tasks`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "STABILIZE_OBS_DIM",
    "TRACK_OBS_DIM",
    "OBSERVATION_LAYOUT",
    "DIVERGENCE_BOUND",
    "stabilize_observation",
    "track_observation",
    "split_stabilize_observation",
    "split_track_observation",
    "stabilize_observation_bounds",
    "track_observation_bounds",
    "wrap_angle",
    "pose_cost",
    "task_reward",
    "failure_flags",
    "forfeit_on_failure",
    "REWARD_BOUND",
    "pose_cost_components",
    "reward_components",
    "failure_components",
    "stabilize_features",
    "track_features",
]

STABILIZE_OBS_DIM = 8
TRACK_OBS_DIM = 20
#: Column names of each task's observation (what a saved agent records of the env it was trained on).
OBSERVATION_LAYOUT = {
    "stabilize": ("x", "y", "cos θ", "sin θ", "v", "ω", "sin wt", "cos wt"),
    "track": (
        "x", "y", "cos θ", "sin θ", "v", "ω", "x_d", "y_d", "cos θ_d", "sin θ_d", "v_d", "ω_d", "v̇_d", "ω̇_d",
        "e_x", "e_y", "sin e_θ", "cos e_θ", "v − v_d", "ω − ω_d",
    ),
}  # fmt: skip


def wrap_angle(angle: ArrayLike) -> Any:
    """Wrap angles to (−π, π]: an array for an array, a float for a Python float (the same bits: Python's ``%``
    on floats is NumPy's ``mod``, tested)."""
    if type(angle) is float:  # the single env's info: no array round trip
        return math.pi - (math.pi - angle) % (2.0 * math.pi)
    return wrap_components(np.asarray(angle, dtype=np.float64))


def wrap_components(angle: Any) -> Any:
    """:func:`wrap_angle`'s formula, element-wise on arrays (or compiled scalars, :mod:`pbc_envs._kernels`)."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)  # = −(mod(−θ + π, 2π) − π) exactly, in three operations


def pose_error_components(x: Any, y: Any, theta: Any, x_d: Any, y_d: Any, theta_d: Any) -> tuple[Any, Any]:
    """``(|p − p_d|, wrap(θ − θ_d))``, the envs' info errors against a target pose, element-wise."""
    return np.hypot(x - x_d, y - y_d), wrap_components(theta - theta_d)


def stabilize_observation(state: ArrayLike, time: ArrayLike, phase_frequency: float) -> NDArray[np.float32]:
    """``[x, y, cos θ, sin θ, v, ω, sin(w t), cos(w t)]`` for states (N, 5) and times (N,)."""
    state = np.asarray(state, dtype=np.float64)
    phase = phase_frequency * np.asarray(time, dtype=np.float64)
    features = stabilize_features(state[..., 0], state[..., 1], state[..., 2], state[..., 3], state[..., 4], phase)
    return np.stack(np.broadcast_arrays(*features), axis=-1).astype(np.float32)


def stabilize_features(x: Any, y: Any, theta: Any, v: Any, omega: Any, phase: Any) -> tuple:
    """The 8 stabilization observation entries (element-wise), ``phase = w t``."""
    return (x, y, np.cos(theta), np.sin(theta), v, omega, np.sin(phase), np.cos(phase))


def split_stabilize_observation(observation: ArrayLike):
    """Inverse of :func:`stabilize_observation`: ``(q, nu, sin wt, cos wt)``; θ is recovered in (−π, π]."""
    obs = np.asarray(observation, dtype=np.float64)
    q = obs[..., 0:3].copy()  # [x, y, ·] copied, then θ in place of cos θ (np.stack's result, without its overhead)
    q[..., 2] = np.arctan2(obs[..., 3], obs[..., 2])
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


def stabilize_observation_bounds(
    arena_size: float, velocity_limits: Sequence[float]
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """``(low, high)`` of the 8 stabilization observation entries: positions ± arena, unit-circle entries ± 1,
    velocities ± velocity limits (the spaces table of ``DiffDriveStabilize-v2``)."""
    v_max, omega_max = velocity_limits
    high = np.array([arena_size, arena_size, 1.0, 1.0, v_max, omega_max, 1.0, 1.0], dtype=np.float32)
    return -high, high


def track_observation_bounds(
    arena_size: float, velocity_limits: Sequence[float], dt: float
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """``(low, high)`` of the 20 tracking observation entries (the spaces table of ``DiffDriveTrack-v2``).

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
    q, q_d = obs[..., 0:3].copy(), obs[..., 6:9].copy()  # as split_stabilize_observation: θ written over cos θ
    q[..., 2] = np.arctan2(obs[..., 3], obs[..., 2])
    q_d[..., 2] = np.arctan2(obs[..., 9], obs[..., 8])
    return q, obs[..., 4:6], q_d, obs[..., 10:12], obs[..., 12:14]


def pose_cost(state: ArrayLike, target_pose: ArrayLike, heading_weight: float = 1.0) -> NDArray[np.float64]:
    """``|p − p_d|² + 2 w_θ (1 − cos(θ − θ_d))`` (m²): the squared pose error, 2π-periodic in heading."""
    state = np.asarray(state, dtype=np.float64)
    target = np.asarray(target_pose, dtype=np.float64)
    return pose_cost_components(
        state[..., 0] - target[..., 0], state[..., 1] - target[..., 1], state[..., 2] - target[..., 2], heading_weight
    )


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
    """``r = 1 − tanh(c / b)``, ``c = |p − p_d|² + 2 w_θ(1 − cos e_θ) + w_u |a|²`` with ``a`` the normalized action
    in [−1, 1]² and ``b = cost_bound``: one unit for being alive minus the step cost saturated smoothly at b
    (≈ 1 − c / b for c ≪ b), so 0 < r ≤ 1 always (reward v2; :func:`forfeit_on_failure` for the failing step)."""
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
    return 1.0 - np.tanh(cost / cost_bound)


#: Largest reward of one step (reward v2): every step's reward lies in [0, REWARD_BOUND].
REWARD_BOUND = 1.0


def forfeit_on_failure(rewards: ArrayLike, terminated: ArrayLike) -> NDArray[np.float64]:
    """The rewards with every terminating failure's step set to 0 (reward v2).

    Every step a robot lives earns ``r ∈ (0, 1]`` (:func:`task_reward`), so a failure at step ``k`` forfeits the
    ``H − k`` steps it would have earned, as Gymnasium's MuJoCo envs do with their alive bonus: failing never
    pays more than surviving, at any discount γ ≤ 1, and no single step is worth more than the per-step bound
    :data:`REWARD_BOUND` (reward v1 charged ``b · (H − k)`` in the failing step: one step of up to −11,480 against
    a per-step bound of −10, which set the scale of every normalized update).

    Args:
        rewards: (N,) per-step rewards (a diverged robot's may be NaN).
        terminated: (N,) bool, the robots whose failure ended the episode at this step.

    Returns:
        (N,) float64 rewards, 0 where ``terminated``.
    """
    return np.where(np.asarray(terminated), 0.0, np.asarray(rewards, dtype=np.float64))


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
