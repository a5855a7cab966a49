r"""Passivity-based pose stabilization of one robot (paper Section IV.A, eqs. (25)–(26), Theorem 1).

.. math::

    \gamma(q,t) = \begin{bmatrix} k_\gamma \sin\theta \sin(w t) \\ 0 \end{bmatrix}, \qquad
    \Psi(q,t) = \begin{bmatrix} x - \dfrac{k_\gamma \sin\theta\cos\theta\cos(w t)}{w\,\tilde m^{1/2}} \\
                                y\cos\theta - x\sin\theta \\ \cos\theta - 1 \\ \sin\theta \end{bmatrix}, \qquad
    W(\bar q) = \tfrac12 \bar q^\top K \bar q = \tfrac12 K_1\bar q_1^2 + \tfrac12 K_2\bar q_2^2 + K_3(1 - \cos\theta),

    \hat H = \tfrac12|M^{1/2}\nu + \gamma|^2 + W(\Psi(q,t)), \qquad
    u = (J_{22} - R_{22})M^{-1/2}\gamma - M^{1/2}\dot\gamma - (\Psi_q J_{12})^\top K\bar q - C\bar y,

with :math:`\dot\gamma = [k_\gamma(\omega\cos\theta \sin wt + w \sin\theta \cos wt), 0]` and
:math:`K = \operatorname{diag}(K_1, K_2, K_3, K_3)`. Along the closed loop :math:`\dot{\hat H} = -\bar y^\top C\bar y`
(Theorem 1; see :mod:`baselines.theorem1`).

**The heading on the circle.** The paper's (25)–(26) use the heading itself, :math:`\gamma_1 = \theta\sin t` and
:math:`\Psi = [x - \theta\cos\theta\cos t/\tilde m^{1/2},\ y\cos\theta - x\sin\theta,\ \theta]`: a law that is not a
function on the circle. Read from (cos θ, sin θ) in (−π, π], it jumps where the heading crosses ±π (a start with
θ₀ ≈ 2.9 rad left the arena with every gain set). Along the flow of PDE (14), :math:`\dot x = a\cos\theta`,
:math:`\dot y = a\sin\theta`, :math:`\dot\theta = 0` with :math:`a = k_\gamma f(\theta)\sin(wt)/\tilde m^{1/2}`, so
(14) holds for :math:`\gamma_1 = k_\gamma f(\theta)\sin wt` and :math:`\Psi_1 = x - k_\gamma f(\theta)\cos\theta\cos(wt)
/(w\tilde m^{1/2})` with *any* f, and any function of θ is a valid further coordinate. This module takes
f = sin (= θ to first order, the paper's law near the target heading) and the heading coordinates
(cos θ − 1, sin θ), whose potential :math:`K_3(1 - \cos\theta) = \tfrac12 K_3\theta^2 + O(\theta^4)` is the paper's
:math:`\tfrac12\theta^2` near θ = 0: the law is smooth on the circle and the energy balance is untouched. The paper
chooses :math:`k_\gamma = w = 1`, :math:`K = I`, :math:`C = \operatorname{diag}(1, 5)` (the ``"paper"`` preset).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.policy import ObservationPolicy, as_gain_matrix
from baselines.sampled_data import advance_robot, pose_rows
from baselines.theorem1 import passive_output, passivity_based_input, storage_function
from pbc_envs import tasks
from pbc_envs.arrays import stack_last
from pbc_envs.dynamics import RobotParams
from pbc_envs.tasks import split_stabilize_observation

__all__ = [
    "advance_phase",
    "StabilizerGains",
    "matched_phase_gains",
    "stabilizer_terms",
    "stabilizer_coordinates",
    "stabilizer_input",
    "stabilizer_storage",
    "stabilizer_output",
    "PBCStabilizer",
]


@dataclass(frozen=True)
class StabilizerGains:
    """Gains of the stabilizer (defaults: the paper's).

    Attributes:
        gamma_amplitude: k_γ in γ = [k_γ sin θ sin(w t), 0] (√kg·m/s).
        gamma_frequency: w (rad/s); must equal the env's ``phase_frequency``.
        potential_weights: (K_1, K_2, K_3) of W = ½K_1 q̄_1² + ½K_2 q̄_2² + K_3(1 − cos θ).
        damping_gain: C (2×2 SPD, or its diagonal).
    """

    gamma_amplitude: float = 1.0
    gamma_frequency: float = 1.0
    potential_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    damping_gain: tuple = field(default=(1.0, 5.0))

    def __post_init__(self) -> None:
        if not np.isfinite(self.gamma_amplitude):
            raise ValueError(f"gamma_amplitude must be finite, got {self.gamma_amplitude!r}")
        if not (np.isfinite(self.gamma_frequency) and self.gamma_frequency > 0):
            raise ValueError(f"gamma_frequency must be finite and > 0, got {self.gamma_frequency!r}")
        weights = np.asarray(self.potential_weights, dtype=np.float64)
        if weights.shape != (3,) or not np.all(np.isfinite(weights)) or np.any(weights <= 0):
            raise ValueError(f"potential_weights must be 3 finite numbers > 0, got {self.potential_weights!r}")
        as_gain_matrix(self.damping_gain, "damping_gain")

    @functools.cached_property
    def component_weights(self) -> NDArray[np.float64]:
        """diag(K) per component of Ψ: ``(K_1, K_2, K_3, K_3)`` (the heading weight serves cos θ − 1 and sin θ)."""
        k1, k2, k3 = self.potential_weights
        return np.array([k1, k2, k3, k3], dtype=np.float64)

    @functools.cached_property
    def damping_matrix(self) -> NDArray[np.float64]:
        """C as a validated 2×2 matrix (computed once)."""
        return as_gain_matrix(self.damping_gain, "damping_gain")


def matched_phase_gains(gains: StabilizerGains | None, phase_frequency: float) -> StabilizerGains:
    """Gains whose w is the env's ``phase_frequency``: the law reads sin(wt), cos(wt) from the observation.

    Raises:
        ValueError: If ``gains`` sets a ``gamma_frequency`` other than the default and the env's.
    """
    if gains is None:
        return StabilizerGains(gamma_frequency=phase_frequency)
    default = StabilizerGains().gamma_frequency
    if gains.gamma_frequency not in (default, phase_frequency):
        raise ValueError(
            f"gains.gamma_frequency = {gains.gamma_frequency} differs from the env's phase_frequency = "
            f"{phase_frequency}; make the env with phase_frequency={gains.gamma_frequency} instead"
        )
    return dataclasses.replace(gains, gamma_frequency=phase_frequency)


def stabilizer_terms(
    q: NDArray, nu: NDArray, sin_wt: NDArray, cos_wt: NDArray, gains: StabilizerGains, params: RobotParams
):
    """Return γ, γ̇, Ψ and ∂Ψ/∂q, shapes (N,2), (N,2), (N,4), (N,4,3) (module docstring)."""
    x, y, theta = q[..., 0], q[..., 1], q[..., 2]
    k, w = gains.gamma_amplitude, gains.gamma_frequency
    zeros = np.zeros_like(theta)
    cos, sin = np.cos(theta), np.sin(theta)
    gamma = stack_last([k * sin * sin_wt, zeros])
    gamma_rate = stack_last([k * (nu[..., 1] * cos * sin_wt + sin * w * cos_wt), zeros])
    scale = k * cos_wt / (w * np.sqrt(params.mass_tilde))
    psi = _psi(x, y, cos, sin, scale)
    jacobian = np.zeros(theta.shape + (4, 3))
    jacobian[..., 0, 0] = 1.0
    jacobian[..., 0, 2] = -scale * (cos * cos - sin * sin)
    jacobian[..., 1, 0] = -sin
    jacobian[..., 1, 1] = cos
    jacobian[..., 1, 2] = -y * sin - x * cos
    jacobian[..., 2, 2] = -sin
    jacobian[..., 3, 2] = cos
    return gamma, gamma_rate, psi, jacobian


def _psi(x: NDArray, y: NDArray, cos: NDArray, sin: NDArray, scale: NDArray) -> NDArray[np.float64]:
    return stack_last([x - scale * sin * cos, y * cos - x * sin, cos - 1.0, sin])


def stabilizer_coordinates(
    q: NDArray, sin_wt: NDArray, cos_wt: NDArray, gains: StabilizerGains, params: RobotParams
) -> NDArray[np.float64]:
    """Ψ alone, shape (N, 4): :func:`stabilizer_terms`' third term (the same numbers), for the callers that need
    no γ, γ̇ or ∂Ψ/∂q (the formation followers' potential gradient, several times a step)."""
    x, y, theta = q[..., 0], q[..., 1], q[..., 2]
    k, w = gains.gamma_amplitude, gains.gamma_frequency
    cos, sin = np.cos(theta), np.sin(theta)
    return _psi(x, y, cos, sin, k * cos_wt / (w * np.sqrt(params.mass_tilde)))


def stabilizer_input(
    q, nu, sin_wt, cos_wt, gains: StabilizerGains, params: RobotParams, nominal_damping: ArrayLike = 0.0
) -> NDArray[np.float64]:
    """The stabilizing input u = [u1, u2] (N, N·m), shape (N, 2)."""
    gamma, gamma_rate, psi, jacobian = stabilizer_terms(q, nu, sin_wt, cos_wt, gains, params)
    weights = gains.component_weights
    return passivity_based_input(
        q, nu, gamma, gamma_rate, jacobian, weights * psi, gains.damping_matrix, params, nominal_damping
    )


def stabilizer_storage(q, nu, sin_wt, cos_wt, gains: StabilizerGains, params: RobotParams) -> NDArray[np.float64]:
    """Closed-loop storage Ĥ = ½|p̄|² + ½ Ψᵀ K Ψ, shape (N,)."""
    gamma, _, psi, _ = stabilizer_terms(q, nu, sin_wt, cos_wt, gains, params)
    potential = 0.5 * np.sum(gains.component_weights * psi**2, axis=-1)
    return storage_function(nu, gamma, potential, params)


def stabilizer_output(q, nu, sin_wt, cos_wt, gains: StabilizerGains, params: RobotParams) -> NDArray[np.float64]:
    """Passive output ȳ = ν + M^{-1/2}γ of :func:`stabilizer_storage`, shape (N, 2)."""
    gamma, _, _, _ = stabilizer_terms(q, nu, sin_wt, cos_wt, gains, params)
    return passive_output(nu, gamma, params)


def advance_phase(sin_wt: NDArray, cos_wt: NDArray, policy: Any) -> NDArray[np.float64]:
    """``[sin w(t + dt), cos w(t + dt)]`` (N, 2) from ``sin wt, cos wt`` (w: the gains' ``gamma_frequency``)."""
    step = policy.gains.gamma_frequency * policy.dt
    return np.stack([sin_wt * np.cos(step) + cos_wt * np.sin(step), cos_wt * np.cos(step) - sin_wt * np.sin(step)], -1)


class PBCStabilizer(ObservationPolicy):
    """The paper's stabilizer as a policy on ``DiffDriveStabilize-v2`` observations (SB3 ``predict`` protocol).

    Args:
        params: Nominal robot parameters the law assumes.
        action_limits: Generalized force/torque (N, N·m) that action ±1 means in the env.
        gains: :class:`StabilizerGains` (paper defaults).
        nominal_damping: R22 diagonal the law compensates (default 0, as in the paper).

    Example:
        >>> import gymnasium as gym, pbc_envs
        >>> env = gym.make("pbc_envs/DiffDriveStabilize-v2")
        >>> policy = PBCStabilizer.for_env(env)
        >>> obs, _ = env.reset(seed=0)
        >>> action, _ = policy.predict(obs, deterministic=True)
    """

    gains_class = StabilizerGains
    observation_dim = tasks.STABILIZE_OBS_DIM

    preset_key = "stabilizer"

    @classmethod
    def for_env(cls, env: Any, gains: StabilizerGains | str | None = None, **options: Any) -> PBCStabilizer:
        """Build from an env: nominal parameters, action limits and the env's phase frequency.

        ``gains``: :class:`StabilizerGains`, ``"paper"`` (default) or ``"tuned"`` (:meth:`preset`).
        """
        chosen = cls.preset(gains) if isinstance(gains, str) else gains
        return super().for_env(env, matched_phase_gains(chosen, env.unwrapped.phase_frequency), **options)

    def control(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, sin_wt, cos_wt = split_stabilize_observation(observation)
        return stabilizer_input(q, nu, sin_wt, cos_wt, self.gains, self.params, self.nominal_damping)

    def storage(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, sin_wt, cos_wt = split_stabilize_observation(observation)
        return stabilizer_storage(q, nu, sin_wt, cos_wt, self.gains, self.params)

    def output(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, sin_wt, cos_wt = split_stabilize_observation(observation)
        return stabilizer_output(q, nu, sin_wt, cos_wt, self.gains, self.params)

    def potential_coordinates(self, observation: NDArray):
        """``(q, q̄, ∂Ψ/∂q)`` with q̄ = Ψ(q, t), the argument of W (0 at the target): shapes (N, 3), (N, 4), (N, 4, 3)."""
        q, nu, sin_wt, cos_wt = split_stabilize_observation(observation)
        _, _, psi, jacobian = stabilizer_terms(q, nu, sin_wt, cos_wt, self.gains, self.params)
        return q, psi, jacobian

    def advance(self, observation: NDArray, inputs: NDArray) -> NDArray[np.float64]:
        """The next observation under the nominal model: the robot by the env's RK4, the phase by w·dt."""
        q, nu, sin_wt, cos_wt = split_stabilize_observation(observation)
        return np.concatenate([pose_rows(*advance_robot(q, nu, inputs, self)), advance_phase(sin_wt, cos_wt, self)], -1)
