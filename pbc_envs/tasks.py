"""Observation, reward and termination of the robot tasks, as pure functions on batched arrays.

The single-robot envs, their native vector versions and the formation env call these functions, so
every equation of a task is written once. Shapes: a leading batch axis ``N`` everywhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs.dynamics import ACTION_DIM, STATE_DIM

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
    "validate_action",
    "validate_state",
    "positive_pair",
]

STABILIZE_OBS_DIM = 8
TRACK_OBS_DIM = 14


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to (−π, π]."""
    angle = np.asarray(angle, dtype=np.float64)
    return -(np.mod(-angle + np.pi, 2.0 * np.pi) - np.pi)


def stabilize_observation(state: ArrayLike, time: ArrayLike, phase_frequency: float) -> NDArray[np.float32]:
    """``[x, y, cos θ, sin θ, v, ω, sin(w t), cos(w t)]`` for states (N, 5) and times (N,)."""
    state = np.asarray(state, dtype=np.float64)
    phase = phase_frequency * np.asarray(time, dtype=np.float64)
    theta = state[..., 2]
    return np.stack(
        [
            state[..., 0],
            state[..., 1],
            np.cos(theta),
            np.sin(theta),
            state[..., 3],
            state[..., 4],
            np.sin(phase) * np.ones_like(theta),
            np.cos(phase) * np.ones_like(theta),
        ],
        axis=-1,
    ).astype(np.float32)


def split_stabilize_observation(observation: ArrayLike):
    """Inverse of :func:`stabilize_observation`: ``(q, nu, sin wt, cos wt)``; θ is recovered in (−π, π]."""
    obs = np.asarray(observation, dtype=np.float64)
    theta = np.arctan2(obs[..., 3], obs[..., 2])
    q = np.stack([obs[..., 0], obs[..., 1], theta], axis=-1)
    return q, obs[..., 4:6], obs[..., 6], obs[..., 7]


def track_observation(
    state: ArrayLike, reference_pose: ArrayLike, reference_velocity: ArrayLike, reference_acceleration: ArrayLike
) -> NDArray[np.float32]:
    """``[x, y, cos θ, sin θ, v, ω, x_d, y_d, cos θ_d, sin θ_d, v_d, ω_d, v̇_d, ω̇_d]`` (N, 14)."""
    state = np.asarray(state, dtype=np.float64)
    ref = np.asarray(reference_pose, dtype=np.float64)
    ref = np.broadcast_to(ref, state.shape[:-1] + (3,))
    velocity = np.broadcast_to(np.asarray(reference_velocity, dtype=np.float64), state.shape[:-1] + (2,))
    acceleration = np.broadcast_to(np.asarray(reference_acceleration, dtype=np.float64), state.shape[:-1] + (2,))
    theta, theta_d = state[..., 2], ref[..., 2]
    return np.concatenate(
        [
            state[..., :2],
            np.cos(theta)[..., None],
            np.sin(theta)[..., None],
            state[..., 3:5],
            ref[..., :2],
            np.cos(theta_d)[..., None],
            np.sin(theta_d)[..., None],
            velocity,
            acceleration,
        ],
        axis=-1,
    ).astype(np.float32)


def split_track_observation(observation: ArrayLike):
    """Inverse of :func:`track_observation`: ``(q, nu, q_d, nu_d, nu_dot_d)`` with angles in (−π, π]."""
    obs = np.asarray(observation, dtype=np.float64)
    q = np.stack([obs[..., 0], obs[..., 1], np.arctan2(obs[..., 3], obs[..., 2])], axis=-1)
    q_d = np.stack([obs[..., 6], obs[..., 7], np.arctan2(obs[..., 9], obs[..., 8])], axis=-1)
    return q, obs[..., 4:6], q_d, obs[..., 10:12], obs[..., 12:14]


def pose_cost(state: ArrayLike, target_pose: ArrayLike, heading_weight: float = 1.0) -> NDArray[np.float64]:
    """``|p − p_d|² + 2 w_θ (1 − cos(θ − θ_d))`` (m²): the squared pose error, 2π-periodic in heading."""
    state = np.asarray(state, dtype=np.float64)
    target = np.asarray(target_pose, dtype=np.float64)
    position_error = state[..., :2] - target[..., :2]
    heading_error = state[..., 2] - target[..., 2]
    return np.sum(position_error**2, axis=-1) + 2.0 * heading_weight * (1.0 - np.cos(heading_error))


def task_reward(
    state: ArrayLike,
    target_pose: ArrayLike,
    action: ArrayLike,
    heading_weight: float,
    effort_weight: float,
) -> NDArray[np.float64]:
    """``r = −(|p − p_d|² + 2 w_θ(1 − cos e_θ) + w_u |a|²)`` with ``a`` the normalized action in [−1, 1]²."""
    action = np.asarray(action, dtype=np.float64)
    return -(pose_cost(state, target_pose, heading_weight) + effort_weight * np.sum(action**2, axis=-1))


def failure_flags(
    state: ArrayLike, arena_size: float, velocity_limits: Sequence[float]
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """Return ``(diverged, out_of_arena, speed_limit)`` per robot.

    ``diverged``: a non-finite state; ``out_of_arena``: ``max(|x|, |y|) > arena_size``;
    ``speed_limit``: ``|v| > v_max`` or ``|ω| > ω_max``.
    """
    state = np.asarray(state, dtype=np.float64)
    diverged = ~np.all(np.isfinite(state), axis=-1)
    with np.errstate(invalid="ignore"):
        out_of_arena = ~diverged & (np.max(np.abs(state[..., :2]), axis=-1) > arena_size)
        speed_limit = ~diverged & (
            (np.abs(state[..., 3]) > velocity_limits[0]) | (np.abs(state[..., 4]) > velocity_limits[1])
        )
    return diverged, out_of_arena, speed_limit


def validate_action(action: ArrayLike, batch_shape: tuple[int, ...] = ()) -> NDArray[np.float64]:
    """Check an action (or a batch) is finite with shape ``batch_shape + (2,)``; clip it to [−1, 1]."""
    try:
        array = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"action must be numeric with shape {batch_shape + (ACTION_DIM,)}, got {action!r}") from error
    expected = batch_shape + (ACTION_DIM,)
    if array.shape != expected:
        raise ValueError(f"action must have shape {expected}, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"action must be finite (no NaN or inf), got {array!r}")
    return np.clip(array, -1.0, 1.0)


def validate_state(state: ArrayLike, name: str = "state", arena_size: float = math.inf) -> NDArray[np.float64]:
    """Check a user-given initial state ``[x, y, θ, v, ω]``: shape (5,), finite, inside the arena."""
    try:
        array = np.asarray(state, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be 5 numbers [x, y, theta, v, omega], got {state!r}") from error
    if array.shape != (STATE_DIM,):
        raise ValueError(f"{name} must have shape (5,) = [x, y, theta, v, omega], got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array!r}")
    if np.max(np.abs(array[:2])) > arena_size:
        raise ValueError(f"{name} position must lie in the arena |x|, |y| <= {arena_size}, got {array[:2]!r}")
    return array


def positive_pair(value: ArrayLike, name: str, unit: str) -> tuple[float, float]:
    """Validate a pair of finite positive numbers (a scalar applies to both) and return it as floats."""
    array = np.broadcast_to(np.asarray(value, dtype=np.float64), (2,))
    if not np.all(np.isfinite(array)) or np.any(array <= 0.0):
        raise ValueError(f"{name} must be two finite numbers > 0 ({unit}), got {value!r}")
    return float(array[0]), float(array[1])
