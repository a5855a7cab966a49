r"""Kanayama et al. (1990) kinematic tracking law with a computed-torque velocity loop (Fierro & Lewis 1997).

The law is written for the axle midpoint (x_a, y_a) = (x − d cos θ, y − d sin θ), which is an exact unicycle
(:mod:`baselines.velocity_loop`); the reference mass-centre pose q_d maps to the axle reference
(x_{da}, y_{da}, θ_d) with the same body velocities ν_d = (v_r, ω_r). Tracking error in the robot frame:

.. math::

    \begin{bmatrix} e_x \\ e_y \end{bmatrix}
        = R(\theta)^\top \begin{bmatrix} x_{da} - x_a \\ y_{da} - y_a \end{bmatrix},
    \qquad e_\theta = \operatorname{wrap}(\theta_d - \theta),

    \dot e_x = \omega e_y - v + v_r\cos e_\theta, \qquad \dot e_y = -\omega e_x + v_r\sin e_\theta, \qquad
    \dot e_\theta = \omega_r - \omega .

Kinematic law (velocity command):

.. math::

    v_c = v_r\cos e_\theta + k_x e_x, \qquad \omega_c = \omega_r + k_y v_r e_y + k_\theta \sin e_\theta .

With :math:`V = \tfrac12(e_x^2 + e_y^2) + (1 - \cos e_\theta)/k_y`, at ν = ν_c:
:math:`\dot V = -k_x e_x^2 - (k_\theta/k_y)\sin^2 e_\theta \le 0` for **any sign of** v_r. Kanayama's original
heading term is :math:`k_\theta v_r \sin e_\theta`, which needs v_r > 0; the paper's circle reference has v_d
changing sign (its heading comes from constraint (29)), so the speed-independent k_θ is used
(``speed_scaled_heading=True`` restores the original). Convergence to zero error needs a persistently exciting
reference (v_r, ω_r not both vanishing), which the circle is.

Dynamic extension: the command is tracked by :func:`baselines.velocity_loop.computed_torque` with

.. math::

    \dot v_c = \dot v_r\cos e_\theta - v_r\sin e_\theta\,\dot e_\theta + k_x\dot e_x, \qquad
    \dot\omega_c = \dot\omega_r + k_y(\dot v_r e_y + v_r\dot e_y) + k_\theta\cos e_\theta\,\dot e_\theta,

evaluated at the measured ν (the reference accelerations ν̇_d come from the observation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from baselines.policy import ObservationPolicy
from baselines.velocity_loop import axle_pose, computed_torque, positive_gain
from pbc_envs import tasks
from pbc_envs.tasks import split_track_observation, wrap_angle

__all__ = ["KanayamaGains", "kanayama_command", "KanayamaTracker"]


@dataclass(frozen=True)
class KanayamaGains:
    """Gains of the Kanayama tracker (defaults measured on the circle scenario, see docs/evaluation.md).

    Attributes:
        k_x: Longitudinal gain (1/s).
        k_y: Lateral gain (1/m²).
        k_theta: Heading gain (1/s; with ``speed_scaled_heading``: 1/m).
        velocity_gain: K_v of the velocity loop, (1/s, 1/s).
        speed_scaled_heading: Use Kanayama's original k_θ v_r sin e_θ (needs v_r > 0).
    """

    k_x: float = 1.0
    k_y: float = 2.0
    k_theta: float = 2.0
    velocity_gain: tuple[float, float] = (5.0, 5.0)
    speed_scaled_heading: bool = False

    def __post_init__(self) -> None:
        for name in ("k_x", "k_y", "k_theta"):
            positive_gain(getattr(self, name), name)
        gains = np.asarray(self.velocity_gain, dtype=np.float64)
        if gains.shape != (2,) or not np.all(np.isfinite(gains)) or np.any(gains <= 0):
            raise ValueError(f"velocity_gain must be two finite numbers > 0 (1/s), got {self.velocity_gain!r}")


def kanayama_command(
    q: NDArray, nu: NDArray, q_d: NDArray, nu_d: NDArray, nu_dot_d: NDArray, gains: KanayamaGains, d: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Velocity command ν_c and its time derivative ν̇_c along the measured motion, each shape (N, 2)."""
    robot, reference = axle_pose(q, d), axle_pose(q_d, d)
    theta = q[..., 2]
    cos, sin = np.cos(theta), np.sin(theta)
    dx, dy = reference[..., 0] - robot[..., 0], reference[..., 1] - robot[..., 1]
    e_x, e_y = cos * dx + sin * dy, -sin * dx + cos * dy
    e_theta = wrap_angle(q_d[..., 2] - theta)
    v, omega = nu[..., 0], nu[..., 1]
    v_r, omega_r = nu_d[..., 0], nu_d[..., 1]
    v_r_dot, omega_r_dot = nu_dot_d[..., 0], nu_dot_d[..., 1]
    heading_scale = v_r if gains.speed_scaled_heading else 1.0
    heading_scale_dot = v_r_dot if gains.speed_scaled_heading else 0.0

    e_x_dot = omega * e_y - v + v_r * np.cos(e_theta)
    e_y_dot = -omega * e_x + v_r * np.sin(e_theta)
    e_theta_dot = omega_r - omega

    v_c = v_r * np.cos(e_theta) + gains.k_x * e_x
    omega_c = omega_r + gains.k_y * v_r * e_y + gains.k_theta * heading_scale * np.sin(e_theta)
    v_c_dot = v_r_dot * np.cos(e_theta) - v_r * np.sin(e_theta) * e_theta_dot + gains.k_x * e_x_dot
    omega_c_dot = (
        omega_r_dot
        + gains.k_y * (v_r_dot * e_y + v_r * e_y_dot)
        + gains.k_theta * (heading_scale_dot * np.sin(e_theta) + heading_scale * np.cos(e_theta) * e_theta_dot)
    )
    return np.stack([v_c, omega_c], axis=-1), np.stack([v_c_dot, omega_c_dot], axis=-1)


class KanayamaTracker(ObservationPolicy):
    """Kanayama tracking law + computed-torque velocity loop on ``DiffDriveTrack-v2`` observations.

    Args:
        params: Nominal robot parameters the law assumes.
        action_limits: Generalized force/torque (N, N·m) that action ±1 means in the env.
        gains: :class:`KanayamaGains`.
        nominal_damping: R22 diagonal the velocity loop compensates (default 0).

    Example:
        >>> import gymnasium as gym, pbc_envs
        >>> env = gym.make("pbc_envs/DiffDriveTrack-v2")
        >>> policy = KanayamaTracker.for_env(env)
        >>> obs, _ = env.reset(seed=0)
        >>> action, _ = policy.predict(obs, deterministic=True)
    """

    gains_class = KanayamaGains
    observation_dim = tasks.TRACK_OBS_DIM

    def control(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, q_d, nu_d, nu_dot_d = split_track_observation(observation)
        command, command_rate = kanayama_command(q, nu, q_d, nu_d, nu_dot_d, self.gains, self.params.d)
        gain = np.asarray(self.gains.velocity_gain, dtype=np.float64)
        return computed_torque(nu, command, command_rate, gain, self.params, self.nominal_damping)
