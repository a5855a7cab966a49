r"""Port-Hamiltonian model of the differential-drive robot (paper eq. 24 in the form of eq. 2).

Everything physical lives here, as pure functions on batched arrays with a leading batch axis,
so the single-robot, vector and multi-agent environments all integrate the same equations.

State layout (``state[..., :]``): ``[x, y, theta, v, omega]`` — mass-centre position (m), heading (rad),
forward body velocity (m/s) and yaw rate (rad/s). The momentum is :math:`p = M\nu`, :math:`\nu = [v, \omega]`.

.. math::

    \dot q = J_{12}(q)\,\nu, \qquad
    M\dot\nu = \bigl(J_{22}(p) - R_{22}\bigr)\nu + u, \qquad
    H(p) = \tfrac12 p^\top M^{-1} p = \tfrac12(\tilde m v^2 + \tilde I \omega^2),

    J_{12}(q) = \begin{bmatrix}\cos\theta & -d\sin\theta\\ \sin\theta & d\cos\theta\\ 0 & 1\end{bmatrix},\quad
    J_{22}(p) = \begin{bmatrix}0 & m d p_2/\tilde I\\ -m d p_2/\tilde I & 0\end{bmatrix},\quad
    M = \operatorname{diag}(\tilde m, \tilde I),

with :math:`\tilde m = m + 2J/r^2`, :math:`\tilde I = I + m d^2 + (l^2/r^2)J`, :math:`u = [u_1, u_2]`,
:math:`u_1 = (\tau_L + \tau_R)/r` (N), :math:`u_2 = l(\tau_R - \tau_L)/(2r)` (N·m), and :math:`R_{22}
= \operatorname{diag}(b_v, b_\omega) \ge 0` the (unmodelled) viscous damping.

Every function accepts ``params`` fields that are floats or arrays broadcastable to the batch shape,
which is how per-robot parameter randomization is expressed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "STATE_DIM",
    "ACTION_DIM",
    "RobotParams",
    "kinematic_matrix",
    "interconnection_matrix",
    "vector_field",
    "rk4_step",
    "hamiltonian",
    "momentum",
    "wheel_torques_to_inputs",
    "inputs_to_wheel_torques",
    "validate_damping",
]

STATE_DIM = 5
ACTION_DIM = 2


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the robot (paper Section IV; defaults are the paper's).

    Attributes:
        d: Distance from the wheel axle to the mass centre (m), > 0.
        l: Distance between the wheels (m), > 0. Used only in the torque map.
        r: Wheel radius (m), > 0.
        m: Total mass (kg), > 0.
        I: Moment of inertia of the body about the mass centre (kg·m²), > 0.
        J: Moment of inertia of each wheel about its axle (kg·m²), ≥ 0.

    Raises:
        ValueError: If a field is non-finite or outside its range; the message names the field.
    """

    d: float = 1.2
    l: float = 1.2  # noqa: E741 - the paper's symbol
    r: float = 0.25
    m: float = 1.0
    I: float = 0.2  # noqa: E741 - the paper's symbol
    J: float = 1.0

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = np.asarray(getattr(self, field.name), dtype=np.float64)
            if not np.all(np.isfinite(value)):
                raise ValueError(f"RobotParams.{field.name} must be finite, got {value!r}")
            lower_ok = np.all(value >= 0.0) if field.name == "J" else np.all(value > 0.0)
            if not lower_ok:
                bound = ">= 0" if field.name == "J" else "> 0"
                raise ValueError(f"RobotParams.{field.name} must be {bound}, got {value!r}")

    @property
    def mass_tilde(self) -> float:
        """Effective translational inertia m̃ = m + 2J/r² (kg)."""
        return self.m + 2.0 * self.J / self.r**2

    @property
    def inertia_tilde(self) -> float:
        """Effective rotational inertia Ĩ = I + m d² + (l²/r²) J (kg·m²)."""
        return self.I + self.m * self.d**2 + (self.l**2 / self.r**2) * self.J

    @property
    def inertia_matrix(self) -> NDArray[np.float64]:
        """M = diag(m̃, Ĩ) (only for scalar parameters)."""
        return np.diag([float(self.mass_tilde), float(self.inertia_tilde)])

    def scaled(self, **factors: float) -> RobotParams:
        """Return a copy with fields multiplied by the given factors, e.g. ``scaled(m=1.5, I=1.5)``."""
        unknown = set(factors) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise TypeError(f"RobotParams has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **{k: getattr(self, k) * v for k, v in factors.items()})


def validate_damping(damping: ArrayLike) -> NDArray[np.float64]:
    """Return the viscous damping diag(R22) = (b_v, b_ω) as a float array, checking it is finite and ≥ 0.

    A scalar applies to both channels.
    """
    values = np.broadcast_to(np.asarray(damping, dtype=np.float64), (2,)).copy()
    if not np.all(np.isfinite(values)) or np.any(values < 0.0):
        raise ValueError(f"damping (diag of R22, N·s/m and N·m·s/rad) must be finite and >= 0, got {values!r}")
    return values


def kinematic_matrix(theta: ArrayLike, d: float) -> NDArray[np.float64]:
    """J12(q), shape (..., 3, 2): maps body velocities ν = [v, ω] to q̇ = [ẋ, ẏ, θ̇]."""
    theta = np.asarray(theta, dtype=np.float64)
    cos, sin = np.cos(theta), np.sin(theta)
    out = np.zeros(theta.shape + (3, 2))
    out[..., 0, 0] = cos
    out[..., 0, 1] = -d * sin
    out[..., 1, 0] = sin
    out[..., 1, 1] = d * cos
    out[..., 2, 1] = 1.0
    return out


def interconnection_matrix(omega: ArrayLike, params: RobotParams) -> NDArray[np.float64]:
    """J22(p), shape (..., 2, 2), with p₂ = Ĩ ω so that the entry m d p₂/Ĩ = m d ω."""
    omega = np.asarray(omega, dtype=np.float64)
    coupling = params.m * params.d * omega
    out = np.zeros(omega.shape + (2, 2))
    out[..., 0, 1] = coupling
    out[..., 1, 0] = -coupling
    return out


def momentum(state: ArrayLike, params: RobotParams) -> NDArray[np.float64]:
    """p = M ν, shape (..., 2)."""
    state = np.asarray(state, dtype=np.float64)
    return np.stack([params.mass_tilde * state[..., 3], params.inertia_tilde * state[..., 4]], axis=-1)


def hamiltonian(state: ArrayLike, params: RobotParams) -> NDArray[np.float64]:
    """Kinetic energy H = ½ pᵀM⁻¹p = ½(m̃ v² + Ĩ ω²) in J, shape (...)."""
    state = np.asarray(state, dtype=np.float64)
    v, omega = state[..., 3], state[..., 4]
    return 0.5 * (params.mass_tilde * v * v + params.inertia_tilde * omega * omega)


def vector_field(
    state: ArrayLike,
    inputs: ArrayLike,
    params: RobotParams,
    damping: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """Time derivative of the state, shape (..., 5).

    Args:
        state: ``[x, y, theta, v, omega]``, shape (..., 5).
        inputs: Generalized force and torque ``u = [u1, u2]`` (N, N·m), shape (..., 2).
        params: Robot parameters (fields may broadcast against the batch shape).
        damping: Viscous damping diag(R22) = (b_v, b_ω), scalar or shape (..., 2).
    """
    state = np.asarray(state, dtype=np.float64)
    inputs = np.asarray(inputs, dtype=np.float64)
    damping = np.asarray(damping, dtype=np.float64)
    theta, v, omega = state[..., 2], state[..., 3], state[..., 4]
    cos, sin = np.cos(theta), np.sin(theta)
    b_v = damping[..., 0] if damping.ndim else damping
    b_omega = damping[..., 1] if damping.ndim else damping
    md = params.m * params.d
    out = np.empty(np.broadcast_shapes(state.shape, inputs.shape[:-1] + (5,)))
    out[..., 0] = v * cos - params.d * omega * sin
    out[..., 1] = v * sin + params.d * omega * cos
    out[..., 2] = omega
    # M ν̇ = J22 ν − R22 ν + u, J22 ν = [m d ω², −m d ω v]
    out[..., 3] = (md * omega * omega - b_v * v + inputs[..., 0]) / params.mass_tilde
    out[..., 4] = (-md * omega * v - b_omega * omega + inputs[..., 1]) / params.inertia_tilde
    return out


def rk4_step(
    state: ArrayLike,
    inputs: ArrayLike,
    params: RobotParams,
    dt: float,
    substeps: int = 1,
    damping: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """Advance the state by ``dt`` seconds with the input held constant (zero-order hold).

    Uses ``substeps`` classical Runge–Kutta 4 steps of ``dt / substeps`` each.
    """
    if not dt > 0.0 or not math.isfinite(dt):
        raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    x = np.array(state, dtype=np.float64)
    h = dt / substeps
    for _ in range(int(substeps)):
        k1 = vector_field(x, inputs, params, damping)
        k2 = vector_field(x + 0.5 * h * k1, inputs, params, damping)
        k3 = vector_field(x + 0.5 * h * k2, inputs, params, damping)
        k4 = vector_field(x + h * k3, inputs, params, damping)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def wheel_torques_to_inputs(torques: ArrayLike, params: RobotParams) -> NDArray[np.float64]:
    """Map wheel torques ``[tau_L, tau_R]`` (N·m) to ``u = [(τL+τR)/r, l(τR−τL)/(2r)]``."""
    torques = np.asarray(torques, dtype=np.float64)
    tau_left, tau_right = torques[..., 0], torques[..., 1]
    return np.stack([(tau_left + tau_right) / params.r, params.l * (tau_right - tau_left) / (2.0 * params.r)], axis=-1)


def inputs_to_wheel_torques(inputs: ArrayLike, params: RobotParams) -> NDArray[np.float64]:
    """Inverse of :func:`wheel_torques_to_inputs`: ``u -> [tau_L, tau_R]`` (N·m)."""
    inputs = np.asarray(inputs, dtype=np.float64)
    total = inputs[..., 0] * params.r  # τL + τR
    difference = 2.0 * params.r * inputs[..., 1] / params.l  # τR − τL
    return np.stack([(total - difference) / 2.0, (total + difference) / 2.0], axis=-1)
