r"""Passivity-based trajectory tracking of one robot (paper Section IV.C, Theorem 1, docs/errata.md, erratum 3).

Kinetic-energy shaping with :math:`\gamma = -M^{1/2}\nu_d(t)` (independent of q), so PDE (14) asks Ψ(·, t)
to be constant along the reference flow :math:`\dot q = J_{12}(q)\nu_d(t)`. That flow is left-invariant on
SE(2) (:math:`g(t) = g(0)\,\Phi(t)`), so :math:`E = g\,g_d(t)^{-1}` is constant along it. With
:math:`e_\theta = \theta - \theta_d` and :math:`(a_x, a_y) = R(e_\theta)\,p_d`:

.. math::

    \Psi(q,t) = \begin{bmatrix} x - a_x \\ y - a_y \\ \cos e_\theta \\ \sin e_\theta \end{bmatrix}, \qquad
    \bar q_d = \Psi(q_d(t), t) = [0, 0, 1, 0]^\top, \qquad
    W = \tfrac12 (\bar q - \bar q_d)^\top K (\bar q - \bar q_d)
      = \tfrac{k_p}{2}|p - R(e_\theta)p_d|^2 + k_\theta (1 - \cos e_\theta),

a smooth function on the circle (an error of 2π is no error). :math:`\bar q_d` is constant, so
:math:`\partial W/\partial t = 0` and the Theorem 1 input becomes

.. math::

    u = -(J_{22}(p) - R_{22})\,\nu_d + M\dot\nu_d - (\Psi_q J_{12})^\top K(\bar q - \bar q_d) - C(\nu - \nu_d),
    \qquad \dot{\hat H} = -\bar y^\top C \bar y, \quad \bar y = \nu - \nu_d,

with :math:`\hat H = \tfrac12 (\nu-\nu_d)^\top M (\nu - \nu_d) + W`.
Paper gains: :math:`K = I`, :math:`C = \operatorname{diag}(1, 5)`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.policy import ObservationPolicy, as_gain_matrix
from baselines.sampled_data import advance_moving_frame, advance_robot
from baselines.theorem1 import passive_output, passivity_based_input, storage_function
from pbc_envs import tasks
from pbc_envs.arrays import stack_last
from pbc_envs.dynamics import RobotParams, inertia_sqrt
from pbc_envs.references import Reference
from pbc_envs.tasks import split_track_observation

__all__ = ["TrackerGains", "tracking_coordinates", "tracker_input", "tracker_storage", "tracker_output", "PBCTracker"]


@dataclass(frozen=True)
class TrackerGains:
    """Gains of the tracker (defaults: the paper's unit weights and C = diag(1, 5)).

    Attributes:
        position_weight: k_p (N/m per m of error, i.e. the stiffness of W in position).
        heading_weight: k_θ (N·m per rad at small error).
        damping_gain: C (2×2 SPD, or its diagonal).
    """

    position_weight: float = 1.0
    heading_weight: float = 1.0
    damping_gain: tuple = (1.0, 5.0)

    def __post_init__(self) -> None:
        for name in ("position_weight", "heading_weight"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        as_gain_matrix(self.damping_gain, "damping_gain")

    @functools.cached_property
    def damping_matrix(self) -> NDArray[np.float64]:
        """C as a validated 2×2 matrix (computed once)."""
        return as_gain_matrix(self.damping_gain, "damping_gain")

    @property
    def potential_weights(self) -> NDArray[np.float64]:
        return np.array([self.position_weight, self.position_weight, self.heading_weight, self.heading_weight])


def tracking_coordinates(q: NDArray, reference_pose: NDArray) -> tuple[NDArray, NDArray]:
    """Ψ(q, t) for the reference pose q_d(t) and its Jacobian ∂Ψ/∂q: shapes (N, 4), (N, 4, 3)."""
    psi, cos, sin, rotated_x, rotated_y = _tracking_terms(q, reference_pose)
    jacobian = np.zeros(cos.shape + (4, 3))
    jacobian[..., 0, 0] = 1.0
    jacobian[..., 0, 2] = rotated_y  # −∂(R p_d)_x/∂θ
    jacobian[..., 1, 1] = 1.0
    jacobian[..., 1, 2] = -rotated_x
    jacobian[..., 2, 2] = -sin
    jacobian[..., 3, 2] = cos
    return psi, jacobian


def _tracking_terms(q: NDArray, reference_pose: NDArray):
    """``(Ψ, cos e_θ, sin e_θ, (R(e_θ) p_d)_x, (R(e_θ) p_d)_y)``: Ψ and what its Jacobian is made of."""
    heading_error = q[..., 2] - reference_pose[..., 2]
    cos, sin = np.cos(heading_error), np.sin(heading_error)
    rotated_x = cos * reference_pose[..., 0] - sin * reference_pose[..., 1]
    rotated_y = sin * reference_pose[..., 0] + cos * reference_pose[..., 1]
    psi = stack_last([q[..., 0] - rotated_x, q[..., 1] - rotated_y, cos, sin])
    return psi, cos, sin, rotated_x, rotated_y


_PSI_AT_REFERENCE = np.array([0.0, 0.0, 1.0, 0.0])


def tracker_potential_coordinates(q: NDArray, q_d: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """``(q, Ψ(q; q_d) − Ψ(q_d; q_d), ∂Ψ/∂q)``: the tracker's potential W = ½ zᵀKz is a function of the middle
    one, z (0 on the reference); shapes (N, 3), (N, 4), (N, 4, 3)."""
    psi, jacobian = tracking_coordinates(q, q_d)
    return q, psi - _PSI_AT_REFERENCE, jacobian


def tracker_input(
    q,
    nu,
    reference_pose,
    reference_velocity,
    reference_acceleration,
    gains: TrackerGains,
    params: RobotParams,
    nominal_damping: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """The tracking input u = [u1, u2] (N, N·m), shape (N, 2)."""
    sqrt_inertia = inertia_sqrt(params)
    psi, jacobian = tracking_coordinates(q, reference_pose)
    gradient = gains.potential_weights * (psi - _PSI_AT_REFERENCE)
    return passivity_based_input(
        q,
        nu,
        -sqrt_inertia * reference_velocity,
        -sqrt_inertia * reference_acceleration,
        jacobian,
        gradient,
        gains.damping_matrix,
        params,
        nominal_damping,
    )


def tracker_storage(
    q, nu, reference_pose, reference_velocity, gains: TrackerGains, params: RobotParams
) -> NDArray[np.float64]:
    """Ĥ = ½(ν − ν_d)ᵀM(ν − ν_d) + W, shape (N,)."""
    psi = _tracking_terms(q, reference_pose)[0]  # Ψ without its Jacobian
    potential = 0.5 * np.sum(gains.potential_weights * (psi - _PSI_AT_REFERENCE) ** 2, axis=-1)
    return storage_function(nu, -inertia_sqrt(params) * reference_velocity, potential, params)


def tracker_output(nu, reference_velocity, params: RobotParams) -> NDArray[np.float64]:
    """Passive output ȳ = ν + M^{-1/2}γ = ν − ν_d of :func:`tracker_storage` (γ = −M^{1/2}ν_d), shape (N, 2)."""
    return passive_output(nu, -inertia_sqrt(params) * reference_velocity, params)


def advance_track_observation(
    observation: NDArray, inputs: NDArray, policy: Any, reference: Reference | None = None, shift: Any = 0.0
) -> NDArray[np.float64]:
    """The 20 tracking entries one period later (float64; :meth:`PBCTracker.advance`): the reference from
    ``reference`` (translated by ``shift``) where its path says where it goes (:meth:`Reference.advance`), else
    as a frame with the observed ν_d and constant ν̇_d."""
    q, nu, q_d, nu_d, nu_dot_d = split_track_observation(observation)
    q1, nu1 = advance_robot(q, nu, inputs, policy)
    shift = np.zeros(3) + np.asarray(shift)
    sample = None if reference is None else reference.advance(q_d - shift, policy.dt, policy.substeps)
    if sample is None:
        q_d1, nu_d1 = advance_moving_frame(q_d, nu_d, nu_dot_d, policy.params, policy.dt, policy.substeps)
    else:
        q_d1, nu_d1, nu_dot_d = sample.pose + shift, sample.velocity, sample.acceleration
    columns = (*q1.T, *nu1.T, *q_d1.T, *nu_d1.T, *np.asarray(nu_dot_d).T)
    return np.stack(tasks.track_features(*columns), axis=-1)


class PBCTracker(ObservationPolicy):
    """The paper's tracker as a policy on ``DiffDriveTrack-v2`` observations (SB3 ``predict`` protocol).

    Args:
        params: Nominal robot parameters the law assumes.
        action_limits: Generalized force/torque (N, N·m) that action ±1 means in the env.
        gains: :class:`TrackerGains` (paper defaults).
        nominal_damping: R22 diagonal the law compensates (default 0).
    """

    gains_class = TrackerGains
    preset_key = "tracker"
    observation_dim = tasks.TRACK_OBS_DIM
    #: The reference path the sampled-data prediction follows (``for_env`` sets the env's).
    reference: Reference | None = None

    def control(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, q_d, nu_d, nu_dot_d = split_track_observation(observation)
        return tracker_input(q, nu, q_d, nu_d, nu_dot_d, self.gains, self.params, self.nominal_damping)

    def storage(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, q_d, nu_d, _ = split_track_observation(observation)
        return tracker_storage(q, nu, q_d, nu_d, self.gains, self.params)

    def output(self, observation: NDArray) -> NDArray[np.float64]:
        _, nu, _, nu_d, _ = split_track_observation(observation)
        return tracker_output(nu, nu_d, self.params)

    def potential_coordinates(self, observation: NDArray):
        """``(q, q̄ − q̄_d, ∂Ψ/∂q)``, the argument of W (0 on the reference): shapes (N, 3), (N, 4), (N, 4, 3)."""
        q, _, q_d, _, _ = split_track_observation(observation)
        return tracker_potential_coordinates(q, q_d)

    def advance(self, observation: NDArray, inputs: NDArray) -> NDArray[np.float64]:
        """The next observation under the nominal model: the robot by the env's RK4, the reference as a frame
        moving with the observed ν_d and constant ν̇_d (:func:`baselines.sampled_data.advance_moving_frame`), or,
        built by ``for_env``, the env's reference (:meth:`~pbc_envs.references.Reference.advance`: the controller
        knows its own reference path)."""
        return advance_track_observation(observation, inputs, self, self.reference)

    @classmethod
    def for_env(cls, env: Any, gains: Any = None, **options: Any) -> PBCTracker:
        """As :meth:`ObservationPolicy.for_env`; the sampled-data form also takes the env's reference path."""
        policy = super().for_env(env, gains, **options)
        policy.reference = getattr(env.unwrapped, "reference", None)
        return policy
