r"""Wheels that slip: the robot as a planar rigid body whose axle may slide sideways and whose wheels may spin.

The paper's model (:mod:`pbc_envs.dynamics`) holds the axle's lateral velocity at zero and the wheels rolling
without slip, so they transmit any torque. With :class:`Traction` both constraints become tyre forces bounded by
the grip; the no-slip model is their limit as the friction coefficient μ and the slip stiffness c grow (tested).

State layout: ``[x, y, θ, v, ω, s, σ_L, σ_R]``: the paper's five entries; ``s``, the lateral velocity of the axle
midpoint in the body frame (m/s, positive to the robot's left); σ_L, σ_R, each wheel's longitudinal slip velocity
r φ̇ − w (m/s: the rim's speed minus the ground speed of the contact point, w_{L,R} = v ∓ (l/2) ω; positive
when the wheel spins forward over the floor). The mass centre, d ahead of the axle, moves with body-frame velocity
``(v, s + d ω)``.

.. math::

    \dot x = v\cos\theta - (s + d\omega)\sin\theta, \quad
    \dot y = v\sin\theta + (s + d\omega)\cos\theta, \quad \dot\theta = \omega,

    m\,(\dot v - \omega(s + d\omega)) = F_L + F_R - b_v v, \qquad
    m\,(\dot s + d\dot\omega + \omega v) = F_s,

    I_b\,\dot\omega = \tfrac{l}{2}(F_R - F_L) - d\,F_s - b_\omega\,\omega, \qquad
    j\,(\dot\sigma_i + \dot w_i) = f_i - F_i \quad (i = L, R),

    F_s = -\mu N \tanh\bigl(c\,s/(\mu N)\bigr), \qquad F_i = \tfrac{\mu N}{2}\tanh\bigl(2c\,\sigma_i/(\mu N)\bigr),
    \qquad N = \lambda\,m g,

with f_i = τ_i / r the wheel torques as forces (f_{R,L} = u₁/2 ± u₂/l from u = [(τ_L+τ_R)/r, l(τ_R−τ_L)/(2r)]) and
j = J/r² each wheel's spin inertia as a mass. Derivation: Newton–Euler for the body (mass m, yaw inertia I_b about
the mass centre) under the two wheels' ground forces F_{L,R} at (−d, ±l/2) from the mass centre and the axle's
lateral force F_s at (−d, 0), and each wheel's spin J φ̈ = τ − r F.

**The no-slip limit is the paper's plant.** With s ≡ σ ≡ 0 the wheel equations give F_i = f_i − j ẇ_i and the
lateral one F_s = m (d ω̇ + ω v); substituted, m̃ v̇ = m d ω² − b_v v + u₁ and (I_b + m d² + l² J/(2r²)) ω̇ =
u₂ − m d ω v − b_ω ω. This is eq. (24) with the paper's Ĩ when I_b = Ĩ − m d² − l² J/(2 r²) = I + l² J/(2 r²): the
paper's Ĩ counts the wheels' spin inertia at l² J/r², twice what two wheels at ±l/2 (the torque map's lever)
carry, so the remainder l² J/(2r²) is lumped into the body's yaw inertia and the limit is the env's plant exactly.

**Energy.** :math:`H = \tfrac12 m (v^2 + (s + d\omega)^2) + \tfrac12 I_b\omega^2 + \tfrac12 j\sum_i (w_i +
\sigma_i)^2` (the paper's H when s = σ = 0). Along solutions

.. math::

    \dot H = \sum_i \tau_i\dot\varphi_i - b_v v^2 - b_\omega\omega^2 + s F_s - \sum_i \sigma_i F_i
    \;\le\; y^\top \tau ,\qquad y = \dot\varphi,

since s F_s ≤ 0 and σ_i F_i ≥ 0: the port is the motors' (torque, wheel speed), friction only dissipates, and at
zero slip y^⊤τ = ν^⊤u, the paper's port (tested along ``solve_ivp``). Each wheel's transmitted force is bounded
by its grip μN/2: a torque beyond it spins the wheel up (σ grows) instead of pushing the robot.

**Normal load.** The drive axle carries N = λ m g, λ = ``axle_load``: a frictionless castor at distance d_c ahead
of the axle takes the rest, and the moment balance about the axle gives λ = 1 − d/d_c (default λ = ½: the castor
at 2 d). Load transfer under acceleration is neglected (a quasi-static load) and the load is split equally
between the wheels (the body is symmetric).

**Parameters.** μ: tyre–floor friction coefficient (rubber on dry concrete ≈ 0.7–1, wet ≈ 0.4–0.6, snow ≈ 0.2–0.3,
ice ≈ 0.05–0.15; J. Y. Wong, *Theory of Ground Vehicles*, 4th ed., Wiley 2008, Table 1.4); c: the axle's slip
stiffness (N·s/m: lateral force per unit of lateral slip velocity below saturation; each wheel has half of it
longitudinally), the linear regime of the tanh law, a smooth regularization of Coulomb friction; g = 9.81 m/s².
The PBC never sees any of this: its observation stays the paper's (a robot does not measure its slip).

Example:
    >>> import gymnasium as gym, pbc_envs
    >>> env = gym.make("pbc_envs/DiffDriveTrack-v2", traction=pbc_envs.Traction(mu=0.5, stiffness=100.0))
    >>> _, info = env.reset(seed=0)
    >>> info["state"].shape
    (8,)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs import validation
from pbc_envs.dynamics import RobotParams

__all__ = [
    "Traction",
    "SLIP_STATE_DIM",
    "TRACTION_RANGES",
    "wheel_forces",
    "slip_state_derivative",
    "slip_rk4_components",
    "slip_energy",
    "slip_rate",
    "slip_vector_field",
    "slip_rk4_step",
    "slip_hamiltonian",
    "lateral_force",
    "ground_forces",
    "motor_power",
    "body_yaw_inertia",
    "ground_speeds",
    "rim_speeds",
]

#: Entries of the state with traction: ``[x, y, θ, v, ω, s, σ_L, σ_R]``.
SLIP_STATE_DIM = 8

#: Accepted range and unit of each :class:`Traction` field.
TRACTION_RANGES = {
    "mu": ((1e-4, 1e6), "friction coefficient, dimensionless"),
    "stiffness": ((1e-3, 1e9), "N·s/m"),
    "axle_load": ((1e-3, 1.0), "share of the weight on the drive axle"),
    "gravity": ((1e-3, 1e3), "m/s²"),
}


@dataclass(frozen=True)
class Traction:
    """Tyre–floor contact of the drive wheels (see the module docstring for the equations).

    Attributes:
        mu: Friction coefficient μ (> 0): the lateral force saturates at μN, each wheel's drive force at μN/2.
        stiffness: Slip stiffness c of the axle (N·s/m, > 0): the lateral force is −c s for small slip s, each
            wheel's drive force c σ/2 for small wheel slip σ.
        axle_load: Share λ of the robot's weight on the drive axle, N = λ m g (0 < λ ≤ 1; default ½, a castor at 2d).
        gravity: g (m/s²).

    Raises:
        ValueError: A field out of its range (the message names ``Traction.<field>`` and the range).
        TypeError: A field that is not a real number.
    """

    mu: float = 1.0
    stiffness: float = 200.0
    axle_load: float = 0.5
    gravity: float = 9.81

    def __post_init__(self) -> None:
        for name, ((low, high), unit) in TRACTION_RANGES.items():
            value = validation.real_number(getattr(self, name), f"Traction.{name}", unit)
            if not (math.isfinite(value) and low <= value <= high):
                raise ValueError(f"Traction.{name} must lie in [{low:g}, {high:g}] ({unit}), got {value!r}")
            object.__setattr__(self, name, value)

    def normal_load(self, mass: Any) -> Any:
        """N = λ m g (N) on the drive axle for the robot mass ``mass`` (kg)."""
        return self.axle_load * mass * self.gravity

    def lateral_limit(self, mass: Any) -> Any:
        """μN (N): the largest lateral force of the axle (each wheel's largest drive force is half of it)."""
        return self.mu * self.normal_load(mass)


def body_yaw_inertia(params: RobotParams) -> Any:
    """I_b = Ĩ − m d² − l² J/(2 r²) (kg·m²): the body's yaw inertia about its mass centre that makes the no-slip
    limit the paper's plant (the module docstring derives it)."""
    return params.inertia_tilde - params.m * params.d**2 - params.l**2 * params.J / (2.0 * params.r**2)


def wheel_forces(u1: Any, u2: Any, track: Any) -> tuple[Any, Any]:
    """The wheel torques as forces ``(f_L, f_R) = (τ_L/r, τ_R/r)`` of the generalized input, element-wise."""
    half, spread = 0.5 * u1, u2 / track
    return half - spread, half + spread


def ground_speeds(v: Any, omega: Any, track: Any) -> tuple[Any, Any]:
    """``(w_L, w_R) = (v − (l/2) ω, v + (l/2) ω)`` (m/s): each wheel's contact-point ground speed, element-wise."""
    half = 0.5 * track
    return v - half * omega, v + half * omega


def rim_speeds(v: Any, omega: Any, sigma_left: Any, sigma_right: Any, track: Any) -> tuple[Any, Any]:
    """``(r φ̇_L, r φ̇_R) = (w_L + σ_L, w_R + σ_R)`` (m/s): each wheel's rim speed, what its encoder measures
    (:func:`ground_speeds` plus the longitudinal slip), element-wise."""
    ground_left, ground_right = ground_speeds(v, omega, track)
    return ground_left + sigma_left, ground_right + sigma_right


def slip_state_derivative(
    theta: Any,
    v: Any,
    omega: Any,
    s: Any,
    sigma_left: Any,
    sigma_right: Any,
    f_left: Any,
    f_right: Any,
    d: Any,
    m: Any,
    yaw_inertia: Any,
    wheel_mass: Any,
    track: Any,
    b_v: Any,
    b_omega: Any,
    lateral_limit: Any,
    stiffness: Any,
) -> tuple[Any, Any, Any, Any, Any, Any, Any, Any]:
    """The slipping plant, element-wise on arrays or scalars: returns (ẋ, ẏ, θ̇, v̇, ω̇, ṡ, σ̇_L, σ̇_R).

    ``f_left``, ``f_right``: the wheel torques as forces (:func:`wheel_forces`); ``yaw_inertia`` = I_b
    (:func:`body_yaw_inertia`); ``wheel_mass`` = J/r²; ``lateral_limit`` = μN. The only copy of these equations.
    """
    cos, sin = np.cos(theta), np.sin(theta)
    lateral = s + d * omega  # lateral velocity of the mass centre (body frame)
    lateral_force = -lateral_limit * np.tanh(stiffness * s / lateral_limit)
    # each wheel: half the grip and half the stiffness of the axle (tanh(c σ / μN) scaled by μN/2)
    force_left = 0.5 * lateral_limit * np.tanh(stiffness * sigma_left / lateral_limit)
    force_right = 0.5 * lateral_limit * np.tanh(stiffness * sigma_right / lateral_limit)
    half_track = 0.5 * track
    v_dot = omega * lateral + (force_left + force_right - b_v * v) / m
    omega_dot = (half_track * (force_right - force_left) - d * lateral_force - b_omega * omega) / yaw_inertia
    return (
        v * cos - lateral * sin,
        v * sin + lateral * cos,
        omega,
        v_dot,
        omega_dot,
        lateral_force / m - omega * v - d * omega_dot,
        (f_left - force_left) / wheel_mass - (v_dot - half_track * omega_dot),
        (f_right - force_right) / wheel_mass - (v_dot + half_track * omega_dot),
    )


def slip_rk4_components(
    x: Any,
    y: Any,
    theta: Any,
    v: Any,
    omega: Any,
    s: Any,
    sigma_left: Any,
    sigma_right: Any,
    f_left: Any,
    f_right: Any,
    d: Any,
    m: Any,
    yaw_inertia: Any,
    wheel_mass: Any,
    track: Any,
    b_v: Any,
    b_omega: Any,
    lateral_limit: Any,
    stiffness: Any,
    h: float,
    substeps: int,
) -> tuple[Any, Any, Any, Any, Any, Any, Any, Any]:
    """``substeps`` classical RK4 steps of length ``h`` of :func:`slip_state_derivative` (torques held)."""
    plant = (f_left, f_right, d, m, yaw_inertia, wheel_mass, track, b_v, b_omega, lateral_limit, stiffness)
    for _ in range(substeps):
        k1 = slip_state_derivative(theta, v, omega, s, sigma_left, sigma_right, *plant)
        k2 = slip_state_derivative(
            theta + 0.5 * h * k1[2],
            v + 0.5 * h * k1[3],
            omega + 0.5 * h * k1[4],
            s + 0.5 * h * k1[5],
            sigma_left + 0.5 * h * k1[6],
            sigma_right + 0.5 * h * k1[7],
            *plant,
        )
        k3 = slip_state_derivative(
            theta + 0.5 * h * k2[2],
            v + 0.5 * h * k2[3],
            omega + 0.5 * h * k2[4],
            s + 0.5 * h * k2[5],
            sigma_left + 0.5 * h * k2[6],
            sigma_right + 0.5 * h * k2[7],
            *plant,
        )
        k4 = slip_state_derivative(
            theta + h * k3[2],
            v + h * k3[3],
            omega + h * k3[4],
            s + h * k3[5],
            sigma_left + h * k3[6],
            sigma_right + h * k3[7],
            *plant,
        )
        sixth = h / 6.0
        x = x + sixth * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        y = y + sixth * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        theta = theta + sixth * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        v = v + sixth * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        omega = omega + sixth * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
        s = s + sixth * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
        sigma_left = sigma_left + sixth * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6])
        sigma_right = sigma_right + sixth * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7])
    return x, y, theta, v, omega, s, sigma_left, sigma_right


def slip_energy(
    v: Any,
    omega: Any,
    s: Any,
    sigma_left: Any,
    sigma_right: Any,
    m: Any,
    d: Any,
    yaw_inertia: Any,
    wheel_mass: Any,
    track: Any,
) -> Any:
    """H = ½ m (v² + (s + d ω)²) + ½ I_b ω² + ½ j Σ (w_i + σ_i)², element-wise (the paper's H at zero slip)."""
    lateral = s + d * omega
    rim_left, rim_right = rim_speeds(v, omega, sigma_left, sigma_right, track)
    return 0.5 * (
        m * (v * v + lateral * lateral)
        + yaw_inertia * omega * omega
        + wheel_mass * (rim_left * rim_left + rim_right * rim_right)
    )


def slip_rate(params: RobotParams, traction: Traction) -> float:
    """A bound (1/s) on the fastest rate of the linearized slip (lateral plus both wheels': RK4 needs h · rate ≲ 1)."""
    yaw = body_yaw_inertia(params)
    wheel_mass = params.J / params.r**2
    lateral = 1.0 / params.m + params.d**2 / yaw
    longitudinal = 0.5 * (1.0 / wheel_mass + 2.0 / params.m + 0.5 * params.l**2 / yaw)
    return float(traction.stiffness * (lateral + longitudinal))


def _plant(
    params: RobotParams, traction: Traction, damping: ArrayLike
) -> tuple[Any, Any, Any, Any, Any, Any, Any, Any, Any]:
    """The plant arguments of :func:`slip_state_derivative` after the wheel forces."""
    if not np.all(np.asarray(params.J) > 0.0):
        raise ValueError(f"traction needs wheels with spin inertia: RobotParams.J must be > 0, got {params.J!r}")
    damping = np.broadcast_to(np.asarray(damping, dtype=np.float64), (2,))
    return (
        params.d,
        params.m,
        body_yaw_inertia(params),
        params.J / params.r**2,
        params.l,
        damping[0],
        damping[1],
        traction.lateral_limit(params.m),
        traction.stiffness,
    )


def lateral_force(state: ArrayLike, params: RobotParams, traction: Traction) -> NDArray[np.float64]:
    """F_s (N), the axle's lateral tyre force at states (..., 8)."""
    s = np.asarray(state, dtype=np.float64)[..., 5]
    limit = traction.lateral_limit(params.m)
    return -limit * np.tanh(traction.stiffness * s / limit)


def ground_forces(state: ArrayLike, params: RobotParams, traction: Traction) -> NDArray[np.float64]:
    """``[F_L, F_R]`` (..., 2) (N): each wheel's longitudinal ground force at states (..., 8)."""
    state = np.asarray(state, dtype=np.float64)
    limit = traction.lateral_limit(params.m)
    return 0.5 * limit * np.tanh(traction.stiffness * state[..., 6:8] / limit)


def motor_power(state: ArrayLike, inputs: ArrayLike, params: RobotParams) -> NDArray[np.float64]:
    """yᵀτ = Σ τ_i φ̇_i (W): the power the motors deliver at states (..., 8) under generalized inputs (..., 2)."""
    state, inputs = np.asarray(state, dtype=np.float64), np.asarray(inputs, dtype=np.float64)
    f_left, f_right = wheel_forces(inputs[..., 0], inputs[..., 1], params.l)
    rim_left, rim_right = rim_speeds(state[..., 3], state[..., 4], state[..., 6], state[..., 7], params.l)
    return f_left * rim_left + f_right * rim_right


def slip_vector_field(
    state: ArrayLike, inputs: ArrayLike, params: RobotParams, traction: Traction, damping: ArrayLike = 0.0
) -> NDArray[np.float64]:
    """Time derivative (..., 8) of states (..., 8) under generalized inputs u (..., 2) (N, N·m)."""
    state = np.asarray(state, dtype=np.float64)
    inputs = np.asarray(inputs, dtype=np.float64)
    f_left, f_right = wheel_forces(inputs[..., 0], inputs[..., 1], params.l)
    theta, v, omega, s, sigma_left, sigma_right = (state[..., index] for index in range(2, SLIP_STATE_DIM))
    derivative = slip_state_derivative(
        theta, v, omega, s, sigma_left, sigma_right, f_left, f_right, *_plant(params, traction, damping)
    )
    return np.stack(np.broadcast_arrays(*derivative), axis=-1)


def slip_rk4_step(
    state: ArrayLike,
    inputs: ArrayLike,
    params: RobotParams,
    traction: Traction,
    dt: float,
    substeps: int = 1,
    damping: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """Advance states (..., 8) by ``dt`` with the input held (``substeps`` RK4 steps)."""
    validation.check_integration(dt, substeps)
    state = np.asarray(state, dtype=np.float64)
    inputs = np.asarray(inputs, dtype=np.float64)
    f_left, f_right = wheel_forces(inputs[..., 0], inputs[..., 1], params.l)
    x, y, theta, v, omega, s, sigma_left, sigma_right = (state[..., index] for index in range(SLIP_STATE_DIM))
    components = slip_rk4_components(
        x,
        y,
        theta,
        v,
        omega,
        s,
        sigma_left,
        sigma_right,
        f_left,
        f_right,
        *_plant(params, traction, damping),
        dt / substeps,
        int(substeps),
    )
    return np.stack(np.broadcast_arrays(*components), axis=-1)


def slip_hamiltonian(state: ArrayLike, params: RobotParams) -> NDArray[np.float64]:
    """H (J) of states (..., 8): :func:`slip_energy`."""
    state = np.asarray(state, dtype=np.float64)
    return slip_energy(
        state[..., 3],
        state[..., 4],
        state[..., 5],
        state[..., 6],
        state[..., 7],
        params.m,
        params.d,
        body_yaw_inertia(params),
        params.J / params.r**2,
        params.l,
    )
