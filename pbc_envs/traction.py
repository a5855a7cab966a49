r"""Wheels that slip: the robot as a planar rigid body whose axle may slide sideways (opt-in plant).

The paper's model (:mod:`pbc_envs.dynamics`) holds the axle's lateral velocity at zero and lets the wheels
transmit any force. With :class:`Traction` the constraint becomes a tyre force and the wheels' grip is bounded;
the no-slip model is its limit as the friction coefficient μ and the cornering stiffness c grow (tested).

State layout: ``[x, y, θ, v, ω, s]``: the paper's five entries and ``s``, the lateral velocity of the axle midpoint
in the body frame (m/s, positive to the robot's left). The mass centre, d ahead of the axle, moves with body-frame
velocity ``(v, s + d ω)``.

.. math::

    \dot x = v\cos\theta - (s + d\omega)\sin\theta, \qquad
    \dot y = v\sin\theta + (s + d\omega)\cos\theta, \qquad \dot\theta = \omega,

    \tilde m\,\dot v = m\,\omega\,(s + d\omega) - b_v v + \bar u_1, \qquad
    (\tilde I - m d^2)\,\dot\omega = \bar u_2 - d\,F_s - b_\omega\,\omega, \qquad
    m\,(\dot s + d\dot\omega) = -m\,\omega v + F_s,

    F_s = -\mu N \tanh\!\bigl(c\,s/(\mu N)\bigr), \qquad N = \lambda\, m g .

Derivation: Newton–Euler for the body (mass m, yaw inertia I about the mass centre) with the wheels' rolling
inertia kept as the paper lumps it (2J/r² in m̃, the rest of Ĩ − I − m d² in the yaw inertia: the wheels still roll
with the ground, see the traction limit below); the lateral tyre force F_s acts at the axle, so its moment about
the mass centre is −d F_s. With s ≡ 0 the third line gives the constraint force F_s = m(d ω̇ + ω v) and the other
two reduce to the paper's eq. (24) exactly (tested bit for bit on the env: ``traction=None`` takes the paper's path).

**Energy.** :math:`H = \tfrac12\tilde m v^2 + \tfrac12 m (s + d\omega)^2 + \tfrac12(\tilde I - m d^2)\omega^2`
(= the paper's H at s = 0), i.e. :math:`H = \tfrac12\nu^\top M\nu` with ν = (v, s, ω) and
:math:`M = \begin{bmatrix}\tilde m&0&0\\0&m&md\\0&md&\tilde I\end{bmatrix} \succ 0`. Along solutions

.. math::

    \dot H = v\bar u_1 + \omega\bar u_2 - b_v v^2 - b_\omega\omega^2 + s F_s \;\le\; y^\top \bar u,
    \qquad s F_s = -\mu N\, s\tanh(c s/\mu N) \le 0,

with y = (v, ω): the gyroscopic terms cancel and friction only dissipates; the plant stays port-Hamiltonian,
:math:`M\dot\nu = (J(\nu) - R(\nu))\nu + B\bar u` (tested along ``solve_ivp``).

**Normal load.** The drive axle carries N = λ m g, λ = ``axle_load``: a frictionless castor at distance d_c ahead
of the axle takes the rest, and the moment balance about the axle gives λ = 1 − d/d_c (default λ = ½: the castor
at 2 d). Load transfer under acceleration is neglected (a quasi-static load), and the load is split equally
between the wheels (the body is symmetric).

**Traction limit (wheel spin as a force cap).** Each wheel's commanded ground force f = τ/r (f_R = ū₁/2 + ū₂/l,
f_L = ū₁/2 − ū₂/l from u = [(τ_L+τ_R)/r, l(τ_R−τ_L)/(2r)]) is transmitted only up to its grip F = μ N/2:
:math:`\bar f = f / (1 + (f/F)^4)^{1/4}` (smooth, odd, |f̄| < min(|f|, F), f̄ → f as F → ∞, 1.5 % short of f at
f = F/2). What the cap withholds spins the wheel; that spin is not modelled (no wheel-speed states), so the cap
is a static map in front of the body and the energy balance above holds for the *transmitted* input ū, the port
between tyre and body. The PBC never sees any of this: its observation stays the paper's (a robot does not
measure its slip).

**Parameters.** μ: tyre–floor friction coefficient (rubber on dry concrete ≈ 0.7–1, wet ≈ 0.4–0.6, ice ≈ 0.05–0.15,
e.g. Wong, *Theory of Ground Vehicles*, 4th ed., Wiley 2008, Table 1.4); c: cornering stiffness of the axle
(N·s/m: the lateral force per unit of lateral slip velocity below saturation, the linear regime of the tanh law,
a Dahl/LuGre-like regularization of Coulomb friction); g = 9.81 m/s².

Example:
    >>> import gymnasium as gym, pbc_envs
    >>> env = gym.make("pbc_envs/DiffDriveTrack-v2", traction=pbc_envs.Traction(mu=0.5, stiffness=100.0))
    >>> _, info = env.reset(seed=0)
    >>> info["state"].shape
    (6,)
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
    "wheel_force_cap",
    "slip_state_derivative",
    "slip_rk4_components",
    "slip_energy",
    "slip_vector_field",
    "slip_rk4_step",
    "slip_hamiltonian",
    "transmitted_inputs",
    "lateral_force",
    "slip_rate",
]

#: Entries of the state with traction: ``[x, y, θ, v, ω, s]``.
SLIP_STATE_DIM = 6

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
        stiffness: Cornering stiffness c (N·s/m, > 0): the lateral force is −c s for small slip s.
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
        """μN (N): the largest lateral force of the axle."""
        return self.mu * self.normal_load(mass)

    def wheel_limit(self, mass: Any) -> Any:
        """μN/2 (N): the largest ground force one wheel transmits."""
        return 0.5 * self.lateral_limit(mass)


def wheel_force_cap(u1: Any, u2: Any, wheel_limit: Any, track: Any) -> tuple[Any, Any]:
    """The transmitted input ū from the commanded u, element-wise: each wheel's force capped smoothly at
    ``wheel_limit`` (N), ``track`` = l (m)."""
    half = 0.5 * u1
    spread = u2 / track
    right, left = half + spread, half - spread
    right = right / (1.0 + (right / wheel_limit) ** 4) ** 0.25
    left = left / (1.0 + (left / wheel_limit) ** 4) ** 0.25
    return right + left, 0.5 * track * (right - left)


def slip_state_derivative(
    theta: Any,
    v: Any,
    omega: Any,
    s: Any,
    u1: Any,
    u2: Any,
    d: Any,
    m: Any,
    mass_tilde: Any,
    body_yaw_inertia: Any,
    b_v: Any,
    b_omega: Any,
    lateral_limit: Any,
    stiffness: Any,
) -> tuple[Any, Any, Any, Any, Any, Any]:
    """The slipping plant, element-wise on arrays or scalars: returns (ẋ, ẏ, θ̇, v̇, ω̇, ṡ).

    ``u1``, ``u2``: the transmitted input ū (after :func:`wheel_force_cap`); ``body_yaw_inertia`` = Ĩ − m d²;
    ``lateral_limit`` = μN. This is the only copy of the slipping equations.
    """
    cos, sin = np.cos(theta), np.sin(theta)
    lateral = s + d * omega  # lateral velocity of the mass centre (body frame)
    force = -lateral_limit * np.tanh(stiffness * s / lateral_limit)
    omega_dot = (u2 - d * force - b_omega * omega) / body_yaw_inertia
    return (
        v * cos - lateral * sin,
        v * sin + lateral * cos,
        omega,
        (m * omega * lateral - b_v * v + u1) / mass_tilde,
        omega_dot,
        force / m - omega * v - d * omega_dot,
    )


def slip_rk4_components(
    x: Any,
    y: Any,
    theta: Any,
    v: Any,
    omega: Any,
    s: Any,
    u1: Any,
    u2: Any,
    d: Any,
    m: Any,
    mass_tilde: Any,
    body_yaw_inertia: Any,
    b_v: Any,
    b_omega: Any,
    lateral_limit: Any,
    stiffness: Any,
    h: float,
    substeps: int,
) -> tuple[Any, Any, Any, Any, Any, Any]:
    """``substeps`` classical RK4 steps of length ``h`` of :func:`slip_state_derivative` (input held)."""
    plant = (u1, u2, d, m, mass_tilde, body_yaw_inertia, b_v, b_omega, lateral_limit, stiffness)
    for _ in range(substeps):
        k1 = slip_state_derivative(theta, v, omega, s, *plant)
        k2 = slip_state_derivative(
            theta + 0.5 * h * k1[2], v + 0.5 * h * k1[3], omega + 0.5 * h * k1[4], s + 0.5 * h * k1[5], *plant
        )
        k3 = slip_state_derivative(
            theta + 0.5 * h * k2[2], v + 0.5 * h * k2[3], omega + 0.5 * h * k2[4], s + 0.5 * h * k2[5], *plant
        )
        k4 = slip_state_derivative(theta + h * k3[2], v + h * k3[3], omega + h * k3[4], s + h * k3[5], *plant)
        sixth = h / 6.0
        x = x + sixth * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        y = y + sixth * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        theta = theta + sixth * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        v = v + sixth * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        omega = omega + sixth * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
        s = s + sixth * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
    return x, y, theta, v, omega, s


def slip_energy(v: Any, omega: Any, s: Any, m: Any, d: Any, mass_tilde: Any, body_yaw_inertia: Any) -> Any:
    """½ m̃ v² + ½ m (s + d ω)² + ½ (Ĩ − m d²) ω², element-wise (the paper's H at s = 0)."""
    lateral = s + d * omega
    return 0.5 * (mass_tilde * v * v + m * lateral * lateral + body_yaw_inertia * omega * omega)


def slip_rate(params: RobotParams, traction: Traction) -> float:
    """The fastest rate (1/s) of the linearized slip, c (1/m + d²/(Ĩ − m d²)): RK4 needs h · rate ≲ 1."""
    body_yaw_inertia = params.inertia_tilde - params.m * params.d**2
    return float(traction.stiffness * (1.0 / params.m + params.d**2 / body_yaw_inertia))


def _plant(params: RobotParams, traction: Traction, damping: ArrayLike) -> tuple[Any, ...]:
    damping = np.broadcast_to(np.asarray(damping, dtype=np.float64), (2,))
    body_yaw_inertia = params.inertia_tilde - params.m * params.d**2
    return (
        params.d,
        params.m,
        params.mass_tilde,
        body_yaw_inertia,
        damping[0],
        damping[1],
        traction.lateral_limit(params.m),
        traction.stiffness,
    )


def transmitted_inputs(inputs: ArrayLike, params: RobotParams, traction: Traction) -> NDArray[np.float64]:
    """ū (..., 2): the commanded generalized force and torque ``inputs`` after the wheels' traction limit."""
    inputs = np.asarray(inputs, dtype=np.float64)
    u1, u2 = wheel_force_cap(inputs[..., 0], inputs[..., 1], traction.wheel_limit(params.m), params.l)
    return np.stack(np.broadcast_arrays(u1, u2), axis=-1)


def lateral_force(state: ArrayLike, params: RobotParams, traction: Traction) -> NDArray[np.float64]:
    """F_s (N), the axle's lateral tyre force at states (..., 6)."""
    s = np.asarray(state, dtype=np.float64)[..., 5]
    limit = traction.lateral_limit(params.m)
    return -limit * np.tanh(traction.stiffness * s / limit)


def slip_vector_field(
    state: ArrayLike, inputs: ArrayLike, params: RobotParams, traction: Traction, damping: ArrayLike = 0.0
) -> NDArray[np.float64]:
    """Time derivative (..., 6) of states (..., 6) under the *commanded* ``inputs`` u (..., 2) (N, N·m): the
    traction limit (:func:`transmitted_inputs`) is applied here."""
    state = np.asarray(state, dtype=np.float64)
    transmitted = transmitted_inputs(inputs, params, traction)
    derivative = slip_state_derivative(
        state[..., 2],
        state[..., 3],
        state[..., 4],
        state[..., 5],
        transmitted[..., 0],
        transmitted[..., 1],
        *_plant(params, traction, damping),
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
    """Advance states (..., 6) by ``dt`` with the commanded input held (``substeps`` RK4 steps)."""
    if not dt > 0.0 or not math.isfinite(dt):
        raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    state = np.asarray(state, dtype=np.float64)
    transmitted = transmitted_inputs(inputs, params, traction)
    components = slip_rk4_components(
        *(state[..., index] for index in range(SLIP_STATE_DIM)),
        transmitted[..., 0],
        transmitted[..., 1],
        *_plant(params, traction, damping),
        dt / substeps,
        int(substeps),
    )
    return np.stack(np.broadcast_arrays(*components), axis=-1)


def slip_hamiltonian(state: ArrayLike, params: RobotParams) -> NDArray[np.float64]:
    """H (J) of states (..., 6): :func:`slip_energy`."""
    state = np.asarray(state, dtype=np.float64)
    body_yaw_inertia = params.inertia_tilde - params.m * params.d**2
    return slip_energy(
        state[..., 3], state[..., 4], state[..., 5], params.m, params.d, params.mass_tilde, body_yaw_inertia
    )
