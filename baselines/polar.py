r"""Polar-coordinate pose stabilizer (Aicardi, Casalino, Bicchi & Balestrino 1995) with a computed-torque loop.

Written for the axle midpoint, an exact unicycle (:mod:`baselines.velocity_loop`). The goal is the mass-centre
pose (0, 0, 0), i.e. the axle pose (−d, 0, 0). With the axle position relative to that goal
(x_r, y_r) = (x_a + d, y_a) and heading φ = θ:

.. math::

    e = \sqrt{x_r^2 + y_r^2}, \qquad \vartheta = \operatorname{atan2}(-y_r, -x_r), \qquad
    \alpha = \operatorname{wrap}(\vartheta - \phi),

    \dot e = -v\cos\alpha, \qquad \dot\vartheta = \frac{v\sin\alpha}{e}, \qquad \dot\alpha = \dot\vartheta - \omega .

Kinematic law (velocity command), gains γ, k, h > 0:

.. math::

    v_c = \gamma\, e\cos\alpha, \qquad
    \omega_c = k\alpha + \gamma\,\frac{\sin\alpha\cos\alpha}{\alpha}\,(\alpha + h\vartheta),

which gives, at ν = ν_c, with :math:`V = \tfrac12 e^2 + \tfrac12(\alpha^2 + h\vartheta^2)`,
:math:`\dot V = -\gamma e^2\cos^2\alpha - k\alpha^2 \le 0`, and (e, α, ϑ) → 0 (Aicardi et al., Sec. III).
The law is smooth away from e = 0 — the polar change of coordinates is what evades Brockett's condition —
and ϑ, α are wrapped to (−π, π] (a negative v_c drives the robot backwards when the goal is behind it).

Dynamic extension: :func:`baselines.velocity_loop.computed_torque` with

.. math::

    \dot v_c = \gamma(\dot e\cos\alpha - e\sin\alpha\,\dot\alpha), \qquad
    \dot\omega_c = k\dot\alpha + \gamma f'(\alpha)\dot\alpha(\alpha + h\vartheta)
        + \gamma f(\alpha)(\dot\alpha + h\dot\vartheta),
    \qquad f(\alpha) = \frac{\sin 2\alpha}{2\alpha},

**Goal region.** At e → 0 the angles α, ϑ are undefined; with sampled control and float32 observations the
sampled-data law becomes ill-conditioned there (measured: it reaches e ≈ 1e-10 m, then noise in α makes it
leave the goal). Inside ``goal_radius`` (default 1 mm) the command is therefore the heading hold
:math:`v_c = 0,\ \omega_c = -k\,\operatorname{wrap}(\phi)`, :math:`\dot\nu_c = (0, -k\omega)`: a turn in place
about the axle, which leaves e unchanged. Outside it, 1/e in :math:`\dot\vartheta` is finite.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from baselines.policy import ObservationPolicy
from baselines.velocity_loop import axle_pose, computed_torque, positive_gain
from pbc_envs import tasks
from pbc_envs.tasks import split_stabilize_observation, wrap_angle

__all__ = ["PolarGains", "polar_command", "PolarStabilizer"]


@dataclass(frozen=True)
class PolarGains:
    """Gains of the polar stabilizer (defaults measured on the Fig. 2 scenario, see docs/evaluation.md).

    Attributes:
        gamma: Distance gain γ (1/s).
        k: Bearing gain k (1/s).
        h: Weight h of the goal-bearing angle ϑ (dimensionless).
        velocity_gain: K_v of the velocity loop, (1/s, 1/s).
        goal_radius: Axle distance to the goal below which the law holds position and only turns (m).
    """

    gamma: float = 0.5
    k: float = 1.5
    h: float = 1.5
    velocity_gain: tuple[float, float] = (5.0, 5.0)
    goal_radius: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("gamma", "k", "h", "goal_radius"):
            positive_gain(getattr(self, name), name)
        gains = np.asarray(self.velocity_gain, dtype=np.float64)
        if gains.shape != (2,) or not np.all(np.isfinite(gains)) or np.any(gains <= 0):
            raise ValueError(f"velocity_gain must be two finite numbers > 0 (1/s), got {self.velocity_gain!r}")


def _sin2_over_2(alpha: NDArray) -> tuple[NDArray, NDArray]:
    """f(α) = sin(2α)/(2α) and f'(α), with the series near α = 0."""
    u = 2.0 * alpha
    f = np.sinc(u / np.pi)
    small = np.abs(u) < 1e-3
    safe = np.where(small, 1.0, u)
    derivative = np.where(small, -u / 3.0 + u**3 / 30.0, (safe * np.cos(safe) - np.sin(safe)) / safe**2)
    return f, 2.0 * derivative


def polar_command(
    q: NDArray, nu: NDArray, gains: PolarGains, d: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Velocity command ν_c and its time derivative ν̇_c along the measured motion, each shape (N, 2)."""
    axle = axle_pose(q, d)
    x_r, y_r, phi = axle[..., 0] + d, axle[..., 1], axle[..., 2]
    e = np.hypot(x_r, y_r)
    bearing = np.arctan2(-y_r, -x_r)
    alpha = wrap_angle(bearing - phi)
    v, omega = nu[..., 0], nu[..., 1]
    f, f_prime = _sin2_over_2(alpha)

    e_dot = -v * np.cos(alpha)
    inside = e < gains.goal_radius
    bearing_dot = v * np.sin(alpha) / np.maximum(e, gains.goal_radius)
    alpha_dot = bearing_dot - omega

    v_c = gains.gamma * e * np.cos(alpha)
    omega_c = gains.k * alpha + gains.gamma * f * (alpha + gains.h * bearing)
    v_c_dot = gains.gamma * (e_dot * np.cos(alpha) - e * np.sin(alpha) * alpha_dot)
    omega_c_dot = (
        gains.k * alpha_dot
        + gains.gamma * f_prime * alpha_dot * (alpha + gains.h * bearing)
        + gains.gamma * f * (alpha_dot + gains.h * bearing_dot)
    )
    heading = wrap_angle(phi)
    v_c, v_c_dot = np.where(inside, 0.0, v_c), np.where(inside, 0.0, v_c_dot)
    omega_c = np.where(inside, -gains.k * heading, omega_c)
    omega_c_dot = np.where(inside, -gains.k * omega, omega_c_dot)
    return np.stack([v_c, omega_c], axis=-1), np.stack([v_c_dot, omega_c_dot], axis=-1)


class PolarStabilizer(ObservationPolicy):
    """Aicardi et al. polar stabilizer + computed-torque velocity loop on ``DiffDriveStabilize-v2`` observations.

    Args:
        params: Nominal robot parameters the law assumes.
        action_limits: Generalized force/torque (N, N·m) that action ±1 means in the env.
        gains: :class:`PolarGains`.
        nominal_damping: R22 diagonal the velocity loop compensates (default 0).

    Example:
        >>> import gymnasium as gym, pbc_envs
        >>> env = gym.make("pbc_envs/DiffDriveStabilize-v2")
        >>> policy = PolarStabilizer.for_env(env)
        >>> obs, _ = env.reset(seed=0)
        >>> action, _ = policy.predict(obs, deterministic=True)
    """

    gains_class = PolarGains
    observation_dim = tasks.STABILIZE_OBS_DIM

    def control(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, _, _ = split_stabilize_observation(observation)
        command, command_rate = polar_command(q, nu, self.gains, self.params.d)
        gain = np.asarray(self.gains.velocity_gain, dtype=np.float64)
        return computed_torque(nu, command, command_rate, gain, self.params, self.nominal_damping)
