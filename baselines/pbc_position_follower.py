r"""Passivity-based tracking of a moving point by the robot's centre of mass (the converging follower law).

The formation error of follower i is a *position* error, :math:`e = p - p^*(t)` with :math:`p^* = p_L + r_i`. The
configuration point :math:`p = (x, y)` sits :math:`d > 0` ahead of the wheel axle (eq. (24)), so its kinematics

.. math::

    \dot p = T(\theta)\,\nu, \qquad T(\theta) = \begin{bmatrix} \cos\theta & -d\sin\theta \\
                                                          \sin\theta & d\cos\theta \end{bmatrix},
    \qquad \det T = d > 0,

are invertible: unlike the full pose (Brockett's obstruction), the position alone can follow any path with a
smooth time-invariant law. The heading is left free. With the point's own velocity and acceleration
:math:`\dot p^*, \ddot p^*` as feed-forward (for a slot of the leader, :math:`\dot p^* = T(\theta_L)\nu_L`,
:math:`\ddot p^* = T'(\theta_L)\omega_L\nu_L + T(\theta_L)\dot\nu_L`, from the communicated leader state), the
desired body velocity and the storage are

.. math::

    \nu^*(q, t) = T(\theta)^{-1}\bigl(\dot p^* - k_e\,\sigma(e)\bigr), \qquad
    \sigma(e) = \frac{e}{\sqrt{1 + |e|^2/\rho^2}},

    \hat H = \tfrac12 (\nu - \nu^*)^\top M (\nu - \nu^*) + \tfrac{k_p}{2}|e|^2 ,

i.e. Theorem 1's structure (:mod:`baselines.theorem1`) with :math:`\gamma = -M^{1/2}\nu^*`, :math:`\bar q = \Psi =
e`, :math:`W = \tfrac{k_p}{2}|\bar q|^2` and the same input

.. math::

    u = (J_{22} - R_{22})M^{-1/2}\gamma - M^{1/2}\dot\gamma - (\Psi_q J_{12})^\top \nabla W - C\bar y,
    \qquad \bar y = \nu - \nu^*, \quad \Psi_q J_{12} = T(\theta),

where :math:`\dot\gamma = -M^{1/2}\dot\nu^*` is the total derivative along the motion (it uses the measured ν and
:math:`\ddot p^*`). Here PDE (14) is *not* solved; instead the kinematic loop is strictly dissipative:

.. math::

    \frac{d}{dt}\tfrac12|\bar p|^2 = -\bar y^\top(C + R_{22})\bar y - \bar y^\top T^\top\nabla W, \qquad
    \frac{dW}{dt} = k_p e^\top(T\nu - \dot p^*) = \bar y^\top T^\top\nabla W - k_p k_e\, e^\top\sigma(e),

so, with the plant's damping :math:`R_{22}` compensated as assumed,

.. math::

    \frac{d\hat H}{dt} = -\bar y^\top (C + R_{22})\,\bar y - k_p k_e \frac{|e|^2}{\sqrt{1 + |e|^2/\rho^2}} \le 0

for every motion of the target point. Ĥ is non-increasing and bounded below, so :math:`\int |e|^2/\sqrt{1+|e|^2/
\rho^2}\,dt < \infty`; with bounded target velocity and acceleration, ė is bounded, and Barbalat's lemma gives
:math:`e \to 0` and :math:`\bar y \to 0`: the follower's position converges to its slot whether the leader moves or
rests. What it assumes: the nominal model (M, d, R22), the target's acceleration known, continuous time and no
saturation of u. What it leaves: the heading, whose zero dynamics at :math:`e = 0` is
:math:`\dot\theta = (\cos\theta\,\dot p^*_y - \sin\theta\,\dot p^*_x)/d` (bounded, and at rest once the target
is). σ saturates the approach speed at :math:`k_e\rho` so that a far target does not demand a large velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.policy import as_gain_matrix
from baselines.theorem1 import passive_output, passivity_based_input, storage_function
from pbc_envs.dynamics import RobotParams, inertia_sqrt

__all__ = [
    "PositionTrackingGains",
    "point_velocity",
    "point_acceleration",
    "position_tracking_terms",
    "position_tracking_input",
    "position_tracking_storage",
    "position_tracking_output",
]


@dataclass(frozen=True)
class PositionTrackingGains:
    """Gains of the position-tracking law (module docstring). Not a law of the paper; the defaults are set by hand
    (``pbc-eval --task formation-stabilize --policy pbc-leader-tracking`` measures them).

    Attributes:
        position_weight: k_p of W = ½ k_p |e|² (N/m).
        approach_rate: k_e of the kinematic loop ė ≈ −k_e σ(e) (1/s).
        approach_radius: ρ of σ(e) = e / √(1 + |e|²/ρ²) (m): the approach speed is at most k_e ρ.
        damping_gain: C (2×2 SPD, or its diagonal).
    """

    position_weight: float = 4.0
    approach_rate: float = 1.0
    approach_radius: float = 0.5
    damping_gain: tuple = field(default=(20.0, 20.0))

    def __post_init__(self) -> None:
        for name in ("position_weight", "approach_rate", "approach_radius"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        as_gain_matrix(self.damping_gain, "damping_gain")

    @property
    def damping_matrix(self) -> NDArray[np.float64]:
        return as_gain_matrix(self.damping_gain, "damping_gain")


def point_velocity(theta: NDArray, nu: NDArray, d: float) -> NDArray[np.float64]:
    """ṗ = T(θ) ν of the configuration point, shape (N, 2)."""
    cos, sin = np.cos(theta), np.sin(theta)
    v, omega = nu[..., 0], nu[..., 1]
    return np.stack([v * cos - d * omega * sin, v * sin + d * omega * cos], axis=-1)


def point_acceleration(theta: NDArray, nu: NDArray, nu_dot: NDArray, d: float) -> NDArray[np.float64]:
    """p̈ = T'(θ) ω ν + T(θ) ν̇ of the configuration point, shape (N, 2)."""
    cos, sin = np.cos(theta), np.sin(theta)
    v, omega = nu[..., 0], nu[..., 1]
    turning = np.stack([-v * sin - d * omega * cos, v * cos - d * omega * sin], axis=-1) * omega[..., None]
    return turning + point_velocity(theta, nu_dot, d)


def saturation(error: NDArray, error_rate: NDArray, radius: float) -> tuple[NDArray, NDArray]:
    """σ(e) = e / √s and its rate Dσ(e) ė = (ė − e (eᵀė) / (ρ² s)) / √s, s = 1 + |e|²/ρ², shapes (N, 2)."""
    stretch = 1.0 + np.sum(error * error, axis=-1, keepdims=True) / radius**2
    along = np.sum(error * error_rate, axis=-1, keepdims=True)
    return error / np.sqrt(stretch), (error_rate - error * along / (radius**2 * stretch)) / np.sqrt(stretch)


def momentum_shift(
    theta: NDArray, omega: NDArray, wanted: NDArray, wanted_rate: NDArray, params: RobotParams
) -> tuple[NDArray, NDArray]:
    """γ = −M^{1/2}ν* and γ̇ for a wanted point velocity w (N, 2) and its rate ẇ: ν* = T(θ)⁻¹w and
    ν̇* = ω (∂T⁻¹/∂θ) w + T⁻¹ ẇ, with T⁻¹ = [[cos θ, sin θ], [−sin θ/d, cos θ/d]]."""
    d = params.d
    cos, sin = np.cos(theta), np.sin(theta)
    wx, wy = wanted[..., 0], wanted[..., 1]
    nu_star = np.stack([cos * wx + sin * wy, (cos * wy - sin * wx) / d], axis=-1)
    wx_dot, wy_dot = wanted_rate[..., 0], wanted_rate[..., 1]
    nu_star_rate = np.stack(
        [
            omega * (-sin * wx + cos * wy) + cos * wx_dot + sin * wy_dot,
            (omega * (-sin * wy - cos * wx) + cos * wy_dot - sin * wx_dot) / d,
        ],
        axis=-1,
    )
    sqrt_inertia = inertia_sqrt(params)
    return -sqrt_inertia * nu_star, -sqrt_inertia * nu_star_rate


def position_jacobian(shape: tuple[int, ...]) -> NDArray[np.float64]:
    """∂Ψ/∂q = [I₂ 0] of the position coordinates Ψ = p − p* (the heading left free), shape (*shape, 2, 3)."""
    jacobian = np.zeros(shape + (2, 3))
    jacobian[..., 0, 0] = 1.0
    jacobian[..., 1, 1] = 1.0
    return jacobian


def position_tracking_terms(
    q: NDArray,
    nu: NDArray,
    target: NDArray,
    target_velocity: NDArray,
    target_acceleration: NDArray,
    gains: PositionTrackingGains,
    params: RobotParams,
):
    """Return γ, γ̇, Ψ = e and ∂Ψ/∂q, shapes (N, 2), (N, 2), (N, 2), (N, 2, 3), for target points (N, 2) moving
    with velocity and acceleration (N, 2) (module docstring)."""
    d, rate, radius = params.d, gains.approach_rate, gains.approach_radius
    theta = q[..., 2]
    error = q[..., :2] - target
    error_rate = point_velocity(theta, nu, d) - target_velocity  # ė along the motion
    saturated, saturated_rate = saturation(error, error_rate, radius)
    wanted = target_velocity - rate * saturated  # ṗ wanted: ṗ* − k_e σ(e)
    wanted_rate = target_acceleration - rate * saturated_rate
    gamma, gamma_rate = momentum_shift(theta, nu[..., 1], wanted, wanted_rate, params)
    return gamma, gamma_rate, error, position_jacobian(theta.shape)


def position_tracking_input(
    q: NDArray,
    nu: NDArray,
    target: NDArray,
    target_velocity: NDArray,
    target_acceleration: NDArray,
    gains: PositionTrackingGains,
    params: RobotParams,
    nominal_damping: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """The input u = [u1, u2] (N, N·m) of the law, shape (N, 2)."""
    gamma, gamma_rate, error, jacobian = position_tracking_terms(
        q, nu, target, target_velocity, target_acceleration, gains, params
    )
    return passivity_based_input(
        q,
        nu,
        gamma,
        gamma_rate,
        jacobian,
        gains.position_weight * error,
        gains.damping_matrix,
        params,
        nominal_damping,
    )


def position_tracking_storage(
    q: NDArray,
    nu: NDArray,
    target: NDArray,
    target_velocity: NDArray,
    gains: PositionTrackingGains,
    params: RobotParams,
) -> NDArray[np.float64]:
    """Ĥ = ½(ν − ν*)ᵀM(ν − ν*) + ½k_p|e|², shape (N,)."""
    gamma, error = _shaping_and_error(q, nu, target, target_velocity, gains, params)
    return storage_function(nu, gamma, 0.5 * gains.position_weight * np.sum(error * error, axis=-1), params)


def position_tracking_output(
    q: NDArray,
    nu: NDArray,
    target: NDArray,
    target_velocity: NDArray,
    gains: PositionTrackingGains,
    params: RobotParams,
) -> NDArray[np.float64]:
    """The passive output ȳ = ν − ν*, shape (N, 2)."""
    gamma, _ = _shaping_and_error(q, nu, target, target_velocity, gains, params)
    return passive_output(nu, gamma, params)


def _shaping_and_error(q, nu, target, target_velocity, gains, params):
    """γ and e (what Ĥ and ȳ need: not the target's acceleration, which only enters γ̇)."""
    zeros = np.zeros_like(target_velocity)
    gamma, _, error, _ = position_tracking_terms(q, nu, target, target_velocity, zeros, gains, params)
    return gamma, error
