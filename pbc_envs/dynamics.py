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

Speed: the equations are written once, in element-wise helpers (:func:`state_derivative`,
:func:`rk4_components`, :func:`kinetic_energy`) that work on NumPy arrays *and* on scalars. The public
functions here call them on arrays; the envs' compiled step (the private ``pbc_envs._kernels``, compiled with numba)
calls the very same helpers row by row.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs import validation
from pbc_envs.arrays import stack_last

__all__ = [
    "STATE_DIM",
    "ACTION_DIM",
    "RobotParams",
    "kinematic_matrix",
    "interconnection_matrix",
    "vector_field",
    "rk4_step",
    "hamiltonian",
    "inertia_sqrt",
    "interconnection_product",
    "wheel_torques_to_inputs",
    "inputs_to_wheel_torques",
    "validate_damping",
    "state_derivative",
    "rk4_components",
    "kinetic_energy",
]

STATE_DIM = 5
ACTION_DIM = 2

#: Accepted range of each :class:`RobotParams` field: a physical robot, with margins of several decades. They keep
#: the inertias m̃, Ĩ and the energy finite, and the reference heading ODE (rate ∝ 1/d) cheap to integrate.
PARAM_RANGES = {
    "d": (0.05, 1e3),
    "l": (1e-3, 1e3),
    "r": (1e-3, 1e3),
    "m": (1e-3, 1e6),
    "I": (1e-6, 1e6),
    "J": (0.0, 1e6),
}
PARAM_UNITS = {"d": "m", "l": "m", "r": "m", "m": "kg", "I": "kg·m²", "J": "kg·m²"}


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
            raw = getattr(self, field.name)
            name = f"RobotParams.{field.name}"
            # A real number, or a NumPy array of them (a batch of plants, as domain randomization builds).
            if isinstance(raw, np.ndarray):
                value = validation.real_array(raw, name)
            else:
                value = np.asarray(validation.real_number(raw, name, PARAM_UNITS[field.name]))
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be finite, got {value!r}")
            lower_ok = np.all(value >= 0.0) if field.name == "J" else np.all(value > 0.0)
            if not lower_ok:
                bound = ">= 0" if field.name == "J" else "> 0"
                raise ValueError(f"{name} must be {bound}, got {value!r}")
            low, high = PARAM_RANGES[field.name]
            if np.any(value > high) or (field.name != "J" and np.any(value < low)):
                allowed = f"[0, {high:g}]" if field.name == "J" else f"[{low:g}, {high:g}]"
                raise ValueError(f"{name} must lie in {allowed} ({PARAM_UNITS[field.name]}), got {value!r}")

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
    array = validation.real_array(damping, "damping", "shape () or (2,)")
    if array.shape not in ((), (1,), (2,)):
        raise ValueError(
            f"damping (diag of R22, N·s/m and N·m·s/rad) must be a number or two numbers, got shape {array.shape}"
        )
    values = np.broadcast_to(array, (2,)).copy()
    if not np.all(np.isfinite(values)) or np.any(values < 0.0):
        raise ValueError(f"damping (diag of R22, N·s/m and N·m·s/rad) must be finite and >= 0, got {values!r}")
    return values


def state_derivative(
    theta: Any,
    v: Any,
    omega: Any,
    u1: Any,
    u2: Any,
    d: Any,
    mass_tilde: Any,
    inertia_tilde: Any,
    md: Any,
    b_v: Any,
    b_omega: Any,
) -> tuple[Any, Any, Any, Any, Any]:
    """The plant equations, element-wise on arrays or scalars: returns (ẋ, ẏ, θ̇, v̇, ω̇).

    ``md`` is m·d; the other arguments are as in :func:`vector_field`. This is the only copy of eq. (24).
    """
    cos, sin = np.cos(theta), np.sin(theta)
    # M ν̇ = J22 ν − R22 ν + u, J22 ν = [m d ω², −m d ω v]
    return (
        v * cos - d * omega * sin,
        v * sin + d * omega * cos,
        omega,
        (md * omega * omega - b_v * v + u1) / mass_tilde,
        (-md * omega * v - b_omega * omega + u2) / inertia_tilde,
    )


def rk4_components(
    x: Any,
    y: Any,
    theta: Any,
    v: Any,
    omega: Any,
    u1: Any,
    u2: Any,
    d: Any,
    mass_tilde: Any,
    inertia_tilde: Any,
    md: Any,
    b_v: Any,
    b_omega: Any,
    h: float,
    substeps: int,
) -> tuple[Any, Any, Any, Any, Any]:
    """``substeps`` classical RK4 steps of length ``h`` on the state components (arrays or scalars).

    Written against :func:`state_derivative`; under numba it is compiled with the compiled derivative.
    """
    # The input and plant coefficients are the same at every stage (zero-order hold).
    plant = (u1, u2, d, mass_tilde, inertia_tilde, md, b_v, b_omega)
    for _ in range(substeps):
        k1 = state_derivative(theta, v, omega, *plant)
        k2 = state_derivative(theta + 0.5 * h * k1[2], v + 0.5 * h * k1[3], omega + 0.5 * h * k1[4], *plant)
        k3 = state_derivative(theta + 0.5 * h * k2[2], v + 0.5 * h * k2[3], omega + 0.5 * h * k2[4], *plant)
        k4 = state_derivative(theta + h * k3[2], v + h * k3[3], omega + h * k3[4], *plant)
        sixth = h / 6.0
        x = x + sixth * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        y = y + sixth * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        theta = theta + sixth * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        v = v + sixth * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        omega = omega + sixth * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
    return x, y, theta, v, omega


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


def hamiltonian(state: ArrayLike, params: RobotParams) -> NDArray[np.float64]:
    """Kinetic energy H = ½ pᵀM⁻¹p = ½(m̃ v² + Ĩ ω²) in J, shape (...)."""
    state = np.asarray(state, dtype=np.float64)
    return kinetic_energy(state[..., 3], state[..., 4], params.mass_tilde, params.inertia_tilde)


def kinetic_energy(v: Any, omega: Any, mass_tilde: Any, inertia_tilde: Any) -> Any:
    """½(m̃ v² + Ĩ ω²), element-wise on arrays or scalars."""
    return 0.5 * (mass_tilde * v * v + inertia_tilde * omega * omega)


def inertia_sqrt(params: RobotParams) -> NDArray[np.float64]:
    """The diagonal of M^{1/2}, ``[√m̃, √Ĩ]``, shape (2,) (or (..., 2) for array-valued parameters); read-only."""
    try:
        return _scalar_inertia_sqrt(params)  # the controllers ask for it several times a step, per robot
    except TypeError:  # array-valued parameters are not hashable: computed each time
        return _inertia_sqrt(params)


def _inertia_sqrt(params: RobotParams) -> NDArray[np.float64]:
    root = np.stack(np.broadcast_arrays(np.sqrt(params.mass_tilde), np.sqrt(params.inertia_tilde)), axis=-1)
    root.flags.writeable = False
    return root


_scalar_inertia_sqrt = functools.lru_cache(maxsize=64)(_inertia_sqrt)


def interconnection_product(
    omega: ArrayLike, vector: ArrayLike, params: RobotParams, damping: ArrayLike = 0.0
) -> NDArray[np.float64]:
    """``(J22(ω) − R22) x = [m d ω x₂ − b_v x₁, −m d ω x₁ − b_ω x₂]`` for x = ``vector`` (..., 2), with J22 at
    the yaw rate ``omega`` (...) and R22 = diag(``damping``); x = ν gives the plant's drift in ``M ν̇``."""
    vector = np.asarray(vector, dtype=np.float64)
    coupling = params.m * params.d * np.asarray(omega, dtype=np.float64)
    damping = np.asarray(damping, dtype=np.float64)
    if damping.ndim == 0:  # the controllers' common case, without broadcast_to's cost (the same scalars)
        b_v = b_omega = damping[()]
    else:
        b_v, b_omega = np.broadcast_to(damping, (2,))
    return stack_last(
        [coupling * vector[..., 1] - b_v * vector[..., 0], -coupling * vector[..., 0] - b_omega * vector[..., 1]]
    )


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
    out = np.empty(np.broadcast_shapes(state.shape, inputs.shape[:-1] + (5,)))
    derivative = state_derivative(
        state[..., 2], state[..., 3], state[..., 4], inputs[..., 0], inputs[..., 1], *_plant(params, damping)
    )
    for index, component in enumerate(derivative):
        out[..., index] = component
    return out


def _plant(params: RobotParams, damping: ArrayLike) -> tuple[Any, Any, Any, Any, Any, Any]:
    """The plant arguments of :func:`state_derivative` / :func:`rk4_components`: ``(d, m̃, Ĩ, m d, b_v, b_ω)``."""
    damping = np.asarray(damping, dtype=np.float64)
    b_v, b_omega = (damping[..., 0], damping[..., 1]) if damping.ndim else (damping, damping)
    return params.d, params.mass_tilde, params.inertia_tilde, params.m * params.d, b_v, b_omega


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
    validation.check_integration(dt, substeps)
    state = np.asarray(state, dtype=np.float64)
    inputs = np.asarray(inputs, dtype=np.float64)
    h = dt / substeps
    components = rk4_components(
        state[..., 0],
        state[..., 1],
        state[..., 2],
        state[..., 3],
        state[..., 4],
        inputs[..., 0],
        inputs[..., 1],
        *_plant(params, damping),
        h,
        int(substeps),
    )
    return np.stack(np.broadcast_arrays(*components), axis=-1)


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
