r"""Passivity-based formation control of a leader and followers (paper Sections IV.B and IV.D).

**Leader.** The single-robot laws: :class:`~baselines.pbc_stabilizer.PBCStabilizer` (to the origin) or
:class:`~baselines.pbc_tracker.PBCTracker` (on the reference :math:`q_d`), with
:math:`\dot{\hat H}_L = -\bar y_L^\top C \bar y_L` in continuous time.

**Followers, stabilization.** Follower i uses the stabilizer's :math:`\gamma` and :math:`\Psi` (eqs. (25)–(26))
with the potential of (28), sign corrected (docs/errata.md, erratum 4):

.. math::

    W_i(\bar q_i, t) = \tfrac12 (\bar q_i - s_i(t))^\top K (\bar q_i - s_i(t)), \qquad
    \bar q_i = \Psi(q_i, t), \qquad s_i(t) = \Psi(q_L(t) + r_i, t),

    \hat H_i = \tfrac12 |M^{1/2}\nu_i + \gamma(q_i, t)|^2 + W_i, \qquad
    u_i = (J_{22} - R_{22})M^{-1/2}\gamma_i - M^{1/2}\dot\gamma_i - (\Psi_q J_{12})^\top K(\bar q_i - s_i) - C\bar y_i,

the Theorem 1 input of :func:`baselines.theorem1.passivity_based_input`. Because the leader moves, W_i depends on
time explicitly and the energy balance of :mod:`baselines.theorem1` reads

.. math::

    \frac{d\hat H_i}{dt} = -\bar y_i^\top C \bar y_i - (\bar q_i - s_i)^\top K \dot s_i, \qquad
    \dot s_i = \Psi_q(q_T, t) J_{12}(\theta_L)\,\bigl(\nu_L + M^{-1/2}\gamma(q_T, t)\bigr), \quad q_T = q_L + r_i,

(the last form uses PDE (14), :math:`\partial_t\Psi = \Psi_q J_{12} M^{-1/2}\gamma`, and :math:`\dot q_T = J_{12}
(\theta_L)\nu_L` since :math:`r_i` is constant with zero heading). This is a cascade: the leader subsystem is
autonomous and drives the follower only through :math:`\dot s_i`. With
:math:`|(\bar q - s)^\top K\dot s| \le \sqrt{2W_i}\,|\dot s_i|_K \le \sqrt{2\hat H_i}\,|\dot s_i|_K`
(:math:`|z|_K = \sqrt{z^\top K z}`) the follower storage obeys

.. math::

    \sqrt{\hat H_i(t)} \le \sqrt{\hat H_i(0)} + \tfrac{1}{\sqrt 2}\int_0^t |\dot s_i(\tau)|_K\, d\tau ,

so it stays bounded whenever the leader's target path has finite length, and it is non-increasing whenever the
leader is at rest at its goal (then :math:`\dot s_i = 0` and :math:`\dot{\hat H}_i = -\bar y_i^\top C\bar y_i`).
It is *not* monotone in general while the leader moves; the tests check the balance pointwise, the bound, and
monotonicity with a resting leader. Like the single-robot stabilizer, θ enters un-wrapped, as in the paper.

**Coordinates.** Ψ of (26) and of the tracker are not translation invariant (e.g. Ψ₂ = y cos θ − x sin θ), so
*where* the origin sits changes the potential landscape. γ and J12 depend on θ only, hence Ψ(q − c, t) solves
PDE (14) for any constant c, and W_i may equally be written in coordinates centred on the follower's slot,
:math:`W_i = \tfrac12|\Psi(q_i - r_i, t) - \Psi(q_L, t)|^2_K` (``slot_centred=True``, the default: the follower
runs the leader's law relative to its slot and the formation behaves the same wherever it is) or literally in
world coordinates, :math:`\tfrac12|\Psi(q_i, t) - \Psi(q_L + r_i, t)|^2_K` (``slot_centred=False``). Everything
above holds for both with :math:`q_T = q_L` or :math:`q_L + r_i`. Measured (paper gains, dt = 0.01, the starts of
:data:`pbc_envs.formation_v0.PAPER_INITIAL_STATES`): stabilization formation errors at 60 s / 300 s are
2.09, 0.21 m / 1.63, 0.29 m (slot) versus 2.28, 1.43 m / 3.29, 0.83 m (world); tracking 0.13, 0.75 m /
0.002, 0.005 m (slot) versus 3.86, 2.46 m / 2.91, 2.51 m (world: heading errors are amplified by |p_d + r_i|).

**Followers with a convergence guarantee** (``follower_law="leader-tracking"``, either mode). The formation
error is a position error, :math:`e_i = p_i - p_L - r_i`, and the configuration point p sits d > 0 ahead of the
axle, so :math:`\dot p = T(\theta)\nu` with T invertible: the position alone is fully actuated. Follower i tracks the
point :math:`p^*_i(t) = p_L(t) + r_i` of the leader's actual trajectory with the leader's velocity and acceleration
as feed-forward (:math:`\dot p^*_i = T(\theta_L)\nu_L`, :math:`\ddot p^*_i = T'(\theta_L)\omega_L\nu_L +
T(\theta_L)\dot\nu_L`) by the law of :mod:`baselines.pbc_position_follower`:

.. math::

    \hat H_i = \tfrac12(\nu_i - \nu_i^*)^\top M(\nu_i - \nu_i^*) + \tfrac{k_p}{2}|e_i|^2, \qquad
    \nu_i^* = T(\theta_i)^{-1}\bigl(\dot p^*_i - k_e\sigma(e_i)\bigr),

    \frac{d\hat H_i}{dt} = -\bar y_i^\top (C + R_{22})\bar y_i - k_p k_e\frac{|e_i|^2}{\sqrt{1 + |e_i|^2/\rho^2}}
    \le 0

for *every* leader motion (derivation there), so :math:`e_i \to 0` by Barbalat's lemma whether the leader moves or
rests — the cascade term of the paper's law is gone, and there is no Brockett obstruction because the follower's
heading is not part of the formation. It needs the leader's acceleration, which the env communicates with
``formation_v0.parallel_env(..., follower_observation="leader_state")`` (the plant equation at the leader's state
under its last input: one control period old in the env, exact in the continuous-time tests).

**Followers that avoid collisions** (``PBCFormation.for_env(env, avoidance=True)`` on a
:mod:`pbc_envs.formation_v1` env): the leader-tracking law with barrier potentials of the sensed robots and obstacles
added to its potential, :class:`baselines.pbc_avoidance.AvoidanceFollower` (derivation and guarantees there);
with ``leader_avoidance=True`` the leader too runs that law, on its reference and the static obstacles
(:class:`baselines.pbc_avoidance.AvoidanceLeader`).

**Followers on the leader's shifted pose** (``follower_law="leader-pose-tracking"``, the first route tried). A
translation of
a feasible trajectory is feasible under (29): with :math:`r_i` of zero heading, :math:`q_T(t) = q_L(t) + r_i` obeys
:math:`\dot q_T = J_{12}(\theta_L)\nu_L` with :math:`\theta_T = \theta_L`, the kinematics of a robot with body
velocity :math:`\nu_L`. So follower i may run the tracking PBC (:mod:`baselines.pbc_tracker`) on the leader's
*actual* trajectory shifted by :math:`r_i`, with the leader's velocity and acceleration as the feed-forward
:math:`\nu_d = \nu_L`, :math:`\dot\nu_d = \dot\nu_L`:

.. math::

    \hat H_i = \tfrac12(\nu_i - \nu_L)^\top M(\nu_i - \nu_L) + \tfrac{k_p}{2}|p_i - r_i - R(e_\theta)p_L|^2
      + k_\theta(1 - \cos e_\theta), \qquad e_\theta = \theta_i - \theta_L,

    u_i = -(J_{22}(p_i) - R_{22})\nu_L + M\dot\nu_L - (\Psi_q J_{12})^\top K(\bar q_i - \bar q_d)
      - C(\nu_i - \nu_L).

The tracker's derivation (Theorem 1 with :math:`\gamma = -M^{1/2}\nu_L`, Ψ constant along the flow of the shifted
leader, :math:`\partial W/\partial t = 0`) goes through unchanged with the reference replaced by
:math:`q_T`, because it only uses :math:`\dot q_T = J_{12}(\theta_T)\nu_d`:

.. math::

    \frac{d\hat H_i}{dt} = -(\nu_i - \nu_L)^\top C(\nu_i - \nu_L) \le 0

for *every* leader motion — the cascade term :math:`(\bar q_i - s_i)^\top K\dot s_i` of the paper's law is gone, so
the formation error is bounded by its start, :math:`\tfrac{k_p}{2}|p_i - p_L - r_i|^2 \le \hat H_i(0)` up to the
heading term, and decreases while the leader moves (the tracker's convergence argument). What the guarantee does not
give: once the leader is at rest (:math:`\nu_L = 0`) the law is a smooth time-invariant feedback, which by Brockett
cannot make an error across the follower's wheel axis vanish; the measured errors (``pbc-eval --task
formation-stabilize --policy pbc-leader-pose-tracking``) show the followers stalling about 0.6 m off; the
position law above has no such limit. It reads the same observations.

**Followers, tracking.** Follower i runs the tracking law on the leader's reference shifted by
:math:`r_i` (:class:`pbc_envs.references.ShiftedReference`, feasible because the relative heading is 0), so its
loop does not depend on the leader's state: :math:`\dot{\hat H}_i = -\bar y_i^\top C\bar y_i` exactly, and
:math:`|q_i - q_L - r_i| \le |q_i - q_d - r_i| + |q_L - q_d| \to 0`.

Every agent acts from its own observation (:mod:`pbc_envs.formation_v0`), so the follower law is also an SB3-style
policy over follower observation batches (:meth:`PBCFormation.predict`).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.pbc_avoidance import AvoidanceFollower, AvoidanceGains, AvoidanceLeader
from baselines.pbc_position_follower import (
    PositionTrackingGains,
    point_acceleration,
    point_velocity,
    position_tracking_input,
    position_tracking_output,
    position_tracking_storage,
)
from baselines.pbc_stabilizer import (
    PBCStabilizer,
    StabilizerGains,
    advance_phase,
    matched_phase_gains,
    stabilizer_coordinates,
    stabilizer_terms,
)
from baselines.pbc_tracker import (
    PBCTracker,
    TrackerGains,
    advance_track_observation,
    tracker_input,
    tracker_output,
    tracker_potential_coordinates,
    tracker_storage,
)
from baselines.policy import ObservationPolicy, preset_gains
from baselines.sampled_data import advance_moving_frame, advance_robot, pose_rows
from baselines.theorem1 import passive_output, passivity_based_input, storage_function
from pbc_envs import formation_v0, formation_v1, tasks
from pbc_envs.dynamics import RobotParams, inertia_sqrt, kinematic_matrix
from pbc_envs.formation_v0 import LEADER, FormationParallelEnv, leader_acceleration
from pbc_envs.references import Reference
from pbc_envs.robot_tasks import ACTION_LIMITS

__all__ = [
    "formation_target",
    "follower_stabilizer_input",
    "follower_stabilizer_storage",
    "follower_stabilizer_output",
    "follower_coordinates",
    "follower_potential_gradient",
    "formation_target_rate",
    "FollowerStabilizer",
    "FollowerTracker",
    "LeaderTrackingFollower",
    "LeaderPoseTrackingFollower",
    "FOLLOWER_LAWS",
    "PBCFormation",
]

#: The follower laws of :class:`PBCFormation`: the paper's (28) / shifted-reference tracker, the position of the
#: leader's actual trajectory shifted by r_i (converges), or its pose with the tracker (module docstring).
FOLLOWER_LAWS = ("paper", "leader-tracking", "leader-pose-tracking")


def formation_target(leader_q: NDArray, offsets: NDArray) -> NDArray[np.float64]:
    """q_T = q_L + r_i (offsets (N, 3) with zero heading), shape (N, 3)."""
    return np.asarray(leader_q, dtype=np.float64) + np.asarray(offsets, dtype=np.float64)


def follower_coordinates(q: NDArray, leader_q: NDArray, offsets: NDArray, slot_centred: bool = True):
    """The follower's pose and target in the frame its Ψ is evaluated in: ``(q − c, q_L + r − c)``.

    ``c = r_i`` (``slot_centred``, default: the leader's coordinates, translation invariant) or ``c = 0``
    (``slot_centred=False``: world coordinates, the literal W_i = ½|Ψ(q_i,t) − Ψ(q_L + r_i,t)|²). Both are valid:
    γ and J12 depend on θ only, so Ψ(q − c, t) solves PDE (14) whenever Ψ does.
    """
    q = np.asarray(q, dtype=np.float64)
    offsets = _broadcast(np.asarray(offsets, dtype=np.float64), q.shape)
    if slot_centred:
        return q - offsets, _broadcast(np.asarray(leader_q, dtype=np.float64), q.shape)
    return q, formation_target(leader_q, offsets)


def _broadcast(array: NDArray, shape: tuple[int, ...]) -> NDArray:
    """``np.broadcast_to(array, shape)``, read-only, skipping broadcast_to's cost where the shape is already
    right (each step of each follower)."""
    if array.shape != shape:
        return np.broadcast_to(array, shape)
    view = array.view()
    view.flags.writeable = False
    return view


def follower_potential_gradient(
    q: NDArray,
    leader_q: NDArray,
    offsets: NDArray,
    sin_wt,
    cos_wt,
    gains: StabilizerGains,
    params: RobotParams,
    slot_centred: bool = True,
) -> NDArray[np.float64]:
    """∇W_i = K(Ψ(q_i − c, t) − Ψ(q_L + r_i − c, t)), shape (N, 3) (c: see :func:`follower_coordinates`)."""
    own, target = follower_coordinates(q, leader_q, offsets, slot_centred)
    psi = stabilizer_coordinates(own, sin_wt, cos_wt, gains, params)
    psi_target = stabilizer_coordinates(target, sin_wt, cos_wt, gains, params)
    return gains.component_weights * (psi - psi_target)


def follower_stabilizer_input(
    q,
    nu,
    leader_q,
    offsets,
    sin_wt,
    cos_wt,
    gains: StabilizerGains,
    params: RobotParams,
    nominal_damping: ArrayLike = 0.0,
    slot_centred: bool = True,
) -> NDArray[np.float64]:
    """The follower's stabilizing input u_i = [u1, u2] (N, N·m), shape (N, 2) (formula in the module docstring)."""
    own, _ = follower_coordinates(q, leader_q, offsets, slot_centred)
    gamma, gamma_rate, _, jacobian = stabilizer_terms(own, nu, sin_wt, cos_wt, gains, params)
    gradient = follower_potential_gradient(q, leader_q, offsets, sin_wt, cos_wt, gains, params, slot_centred)
    damping_gain = gains.damping_matrix
    return passivity_based_input(own, nu, gamma, gamma_rate, jacobian, gradient, damping_gain, params, nominal_damping)


def follower_stabilizer_storage(
    q, nu, leader_q, offsets, sin_wt, cos_wt, gains: StabilizerGains, params: RobotParams, slot_centred: bool = True
) -> NDArray[np.float64]:
    """Ĥ_i = ½|M^{1/2}ν_i + γ(q_i, t)|² + ½(q̄_i − s_i)ᵀK(q̄_i − s_i), shape (N,)."""
    own, _ = follower_coordinates(q, leader_q, offsets, slot_centred)
    gamma, _, _, _ = stabilizer_terms(own, nu, sin_wt, cos_wt, gains, params)
    gradient = follower_potential_gradient(q, leader_q, offsets, sin_wt, cos_wt, gains, params, slot_centred)
    potential = 0.5 * np.sum(gradient**2 / gains.component_weights, axis=-1)
    return storage_function(nu, gamma, potential, params)


def follower_stabilizer_output(
    q, nu, leader_q, offsets, sin_wt, cos_wt, gains: StabilizerGains, params: RobotParams, slot_centred: bool = True
) -> NDArray[np.float64]:
    """Passive output ȳ_i = ν_i + M^{-1/2}γ(q_i, t) of :func:`follower_stabilizer_storage`, shape (N, 2)."""
    own, _ = follower_coordinates(q, leader_q, offsets, slot_centred)
    gamma, _, _, _ = stabilizer_terms(own, nu, sin_wt, cos_wt, gains, params)
    return passive_output(nu, gamma, params)


def formation_target_rate(
    leader_q,
    leader_nu,
    offsets,
    sin_wt,
    cos_wt,
    gains: StabilizerGains,
    params: RobotParams,
    slot_centred: bool = True,
) -> NDArray[np.float64]:
    """ṡ_i = d/dt Ψ(q_T, t) = Ψ_q(q_T) J12(θ_L)(ν_L + M^{-1/2}γ(q_T, t)), q_T = q_L + r_i − c, shape (N, 3)."""
    offsets = np.asarray(offsets, dtype=np.float64)
    leader_q = np.broadcast_to(np.asarray(leader_q, dtype=np.float64), offsets.shape)
    target = leader_q if slot_centred else formation_target(leader_q, offsets)
    leader_nu = np.broadcast_to(np.asarray(leader_nu, dtype=np.float64), target.shape[:-1] + (2,))
    gamma, _, _, jacobian = stabilizer_terms(target, leader_nu, sin_wt, cos_wt, gains, params)
    velocity = kinematic_matrix(target[..., 2], params.d) @ (leader_nu + gamma / inertia_sqrt(params))[..., None]
    return (jacobian @ velocity)[..., 0]


def _leader_state(observation: NDArray, q: NDArray):
    """``(q_L, ν_L, r)`` from a follower observation's leader block and the follower's pose ``q`` (θ_L wrapped)."""
    relative, leader_nu, offsets = formation_v0.split_leader_block(observation)
    leader_q = q + relative
    leader_q[..., 2] = tasks.wrap_angle(leader_q[..., 2])
    return leader_q, leader_nu, offsets


def _pose_and_velocity(observation: NDArray):
    """``(q, ν)`` from the first six entries ``[x, y, cos θ, sin θ, v, ω]`` of any follower observation."""
    obs = np.asarray(observation, dtype=np.float64)
    q = obs[..., 0:3].copy()  # as tasks.split_track_observation: θ written over cos θ
    q[..., 2] = np.arctan2(obs[..., 3], obs[..., 2])
    return q, obs[..., 4:6]


def _split_follower_stabilize(observation: NDArray):
    q, nu, sin_wt, cos_wt = tasks.split_stabilize_observation(observation[..., : tasks.STABILIZE_OBS_DIM])
    return (q, nu, sin_wt, cos_wt, *_leader_state(observation, q))


class _FollowerPolicy(ObservationPolicy):
    """A follower law: the observation policy plus the choice of coordinates for Ψ and what the env's follower
    observation holds (``follower_observation``: ``"leader_state"`` adds the leader's acceleration)."""

    def __init__(
        self,
        params: RobotParams | None = None,
        action_limits: tuple[float, float] = ACTION_LIMITS,
        gains: StabilizerGains | TrackerGains | PositionTrackingGains | None = None,
        nominal_damping: ArrayLike = 0.0,
        slot_centred: bool = True,
        follower_observation: str = "relative_pose",
    ) -> None:
        super().__init__(params, action_limits, gains, nominal_damping)
        self.slot_centred = bool(slot_centred)
        if follower_observation not in formation_v0.FOLLOWER_OBSERVATIONS:
            raise ValueError(
                f"follower_observation must be one of {formation_v0.FOLLOWER_OBSERVATIONS}, "
                f"got {follower_observation!r}"
            )
        self.follower_observation = follower_observation
        if follower_observation == "leader_state":
            self.observation_dim = type(self).observation_dim + formation_v0.LEADER_ACCELERATION_DIM


class FollowerStabilizer(_FollowerPolicy):
    """The follower's formation-stabilization PBC on ``formation_v0`` follower observations (16 entries).

    Args:
        params: Nominal robot parameters. action_limits: u at action ±1 (N, N·m).
        gains: :class:`~baselines.pbc_stabilizer.StabilizerGains` (paper defaults; ``gamma_frequency`` must be the
            env's ``phase_frequency``). nominal_damping: R22 diagonal the law compensates (default 0).
        slot_centred: Evaluate Ψ in coordinates centred on the slot (default) or the world origin
            (:func:`follower_coordinates`).
    """

    gains_class = StabilizerGains
    observation_dim = tasks.STABILIZE_OBS_DIM + formation_v0.LEADER_BLOCK_DIM

    def control(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, sin_wt, cos_wt, leader_q, _, offsets = _split_follower_stabilize(observation)
        return follower_stabilizer_input(
            q, nu, leader_q, offsets, sin_wt, cos_wt, self.gains, self.params, self.nominal_damping, self.slot_centred
        )

    def storage(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, sin_wt, cos_wt, leader_q, _, offsets = _split_follower_stabilize(observation)
        return follower_stabilizer_storage(
            q, nu, leader_q, offsets, sin_wt, cos_wt, self.gains, self.params, self.slot_centred
        )

    def output(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, sin_wt, cos_wt, leader_q, _, offsets = _split_follower_stabilize(observation)
        return follower_stabilizer_output(
            q, nu, leader_q, offsets, sin_wt, cos_wt, self.gains, self.params, self.slot_centred
        )

    def advance(self, observation: NDArray, inputs: NDArray) -> NDArray[np.float64]:
        """The next observation under the nominal model: the follower by the env's RK4, the phase by w·dt, the
        leader as a frame with its observed velocity (and acceleration, with ``"leader_state"``; else 0)."""
        q, nu, sin_wt, cos_wt, _, _, _ = _split_follower_stabilize(observation)
        q1, nu1 = advance_robot(q, nu, inputs, self)
        own = np.concatenate([pose_rows(q1, nu1), advance_phase(sin_wt, cos_wt, self)], axis=-1)
        return _with_moved_leader(observation, own, q, q1, self)


class _TrackerOnTarget(_FollowerPolicy):
    """A follower running the tracker against the target its ``_split`` reads from the observation
    (``(q, ν, q_d, ν_d, ν̇_d)``)."""

    gains_class = TrackerGains

    def _split(self, observation: NDArray):
        raise NotImplementedError

    def control(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, q_d, nu_d, nu_dot_d = self._split(observation)
        return tracker_input(q, nu, q_d, nu_d, nu_dot_d, self.gains, self.params, self.nominal_damping)

    def storage(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, q_d, nu_d, _ = self._split(observation)
        return tracker_storage(q, nu, q_d, nu_d, self.gains, self.params)

    def output(self, observation: NDArray) -> NDArray[np.float64]:
        _, nu, _, nu_d, _ = self._split(observation)
        return tracker_output(nu, nu_d, self.params)

    def potential_coordinates(self, observation: NDArray):
        """``(q, z, ∂Ψ/∂q)`` of the tracker's potential against this follower's target (in the coordinates
        ``_split`` gives), so :class:`baselines.learned_potential.ShapedPBC` shapes a follower as it shapes the
        tracker."""
        q, _, q_d, _, _ = self._split(observation)
        return tracker_potential_coordinates(q, q_d)


class FollowerTracker(_TrackerOnTarget):
    """The follower's formation-tracking PBC: the tracker on the shifted reference in obs[0:14] (22 entries).

    With ``slot_centred`` (default) the tracker's Ψ is evaluated at ``(q_i − r_i; q_d)`` instead of
    ``(q_i; q_d + r_i)`` — the same law in coordinates centred on the slot (see :func:`follower_coordinates`).
    """

    observation_dim = tasks.TRACK_OBS_DIM + formation_v0.LEADER_BLOCK_DIM

    def _split(self, observation: NDArray):
        q, nu, q_d, nu_d, nu_dot_d = tasks.split_track_observation(observation[..., : tasks.TRACK_OBS_DIM])
        if self.slot_centred:
            _, _, offsets = formation_v0.split_leader_block(observation)
            q, q_d = q - offsets, q_d - offsets
        return q, nu, q_d, nu_d, nu_dot_d

    #: The leader's reference path (``PBCFormation.for_env`` sets the env's); followers track it shifted by r_i.
    reference: Reference | None = None

    def advance(self, observation: NDArray, inputs: NDArray) -> NDArray[np.float64]:
        """The next observation under the nominal model: the own block as :meth:`PBCTracker.advance` on the
        leader's reference shifted by r_i; the leader block (only its offsets enter Ĥ_i) kept."""
        _, _, offsets = formation_v0.split_leader_block(observation)
        own = advance_track_observation(observation[..., : tasks.TRACK_OBS_DIM], inputs, self, self.reference, offsets)
        return np.concatenate([own, observation[..., tasks.TRACK_OBS_DIM :]], axis=-1)


class _LeaderStateFollower(_FollowerPolicy):
    """A follower law that reads ``follower_observation="leader_state"`` observations of either mode (18 or 30
    entries): the follower's pose and velocity (entries 0–5), the leader's acceleration and the leader block.

    Args:
        mode: The env's mode (``"stabilize"`` or ``"track"``; sets the width of the own block).
        params, action_limits, nominal_damping: As :class:`FollowerTracker`.
        gains: The law's gains (its ``gains_class``; defaults if None).
        slot_centred: Coordinates centred on the slot (default) or the world origin (:func:`follower_coordinates`).
    """

    observation_dim = tasks.STABILIZE_OBS_DIM + formation_v0.LEADER_BLOCK_DIM

    def __init__(
        self,
        mode: str = "stabilize",
        params: RobotParams | None = None,
        action_limits: tuple[float, float] = ACTION_LIMITS,
        gains: Any = None,
        nominal_damping: ArrayLike = 0.0,
        slot_centred: bool = True,
    ) -> None:
        super().__init__(params, action_limits, gains, nominal_damping, slot_centred, "leader_state")
        formation_v0.check_mode(mode)
        own = tasks.STABILIZE_OBS_DIM if mode == "stabilize" else tasks.TRACK_OBS_DIM
        self.observation_dim = own + formation_v0.LEADER_ACCELERATION_DIM + formation_v0.LEADER_BLOCK_DIM

    def advance(self, observation: NDArray, inputs: NDArray) -> NDArray[np.float64]:
        """The next observation under the nominal model: the follower by the env's RK4, the leader as a frame with
        its communicated velocity and acceleration (exact if its input is held over the period)."""
        obs = np.asarray(observation, dtype=np.float64)
        q, nu = _pose_and_velocity(obs)
        q1, nu1 = advance_robot(q, nu, inputs, self)
        own = obs[..., : self.observation_dim - formation_v0.LEADER_BLOCK_DIM - formation_v0.LEADER_ACCELERATION_DIM]
        own = np.concatenate([pose_rows(q1, nu1), own[..., 6:]], axis=-1)
        return _with_moved_leader(obs, own, q, q1, self)


class LeaderTrackingFollower(_LeaderStateFollower):
    """Follower i's position tracks the leader's actual trajectory shifted by r_i, p_L(t) + r_i, with the leader's
    velocity and acceleration as feed-forward (``follower_law="leader-tracking"``, :mod:`baselines.
    pbc_position_follower`): dĤ_i/dt = −ȳᵀ(C + R22)ȳ − k_p k_e|e|²/√(1 + |e|²/ρ²) for every leader motion, so the
    formation error e = p_i − p_L − r_i converges to 0 (the heading is left free).

    Args: as :class:`_LeaderStateFollower`, ``gains`` a :class:`~baselines.pbc_position_follower.
    PositionTrackingGains` (the law is translation invariant: ``slot_centred`` changes nothing).
    """

    gains_class = PositionTrackingGains

    def _split(self, observation: NDArray):
        """``(q, ν, p*, ṗ*, p̈*)``: the follower against its slot of the leader, moving with the leader."""
        q, nu = _pose_and_velocity(observation)
        leader_q, leader_nu, offsets = _leader_state(observation, q)
        d, theta_l = self.params.d, leader_q[..., 2]
        target = leader_q[..., :2] + offsets[..., :2]
        velocity = point_velocity(theta_l, leader_nu, d)
        acceleration = point_acceleration(theta_l, leader_nu, leader_acceleration(observation), d)
        return q, nu, target, velocity, acceleration

    def control(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, target, velocity, acceleration = self._split(observation)
        return position_tracking_input(
            q, nu, target, velocity, acceleration, self.gains, self.params, self.nominal_damping
        )

    def storage(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, target, velocity, _ = self._split(observation)
        return position_tracking_storage(q, nu, target, velocity, self.gains, self.params)

    def output(self, observation: NDArray) -> NDArray[np.float64]:
        q, nu, target, velocity, _ = self._split(observation)
        return position_tracking_output(q, nu, target, velocity, self.gains, self.params)


class LeaderPoseTrackingFollower(_LeaderStateFollower, _TrackerOnTarget):
    """Follower i runs the tracker on the leader's actual *pose* trajectory shifted by r_i (``follower_law=
    "leader-pose-tracking"``, module docstring): dĤ_i/dt = −(ν_i − ν_L)ᵀC(ν_i − ν_L) for every leader motion, but
    with the leader at rest it stalls (Brockett). ``gains``: :class:`~baselines.pbc_tracker.TrackerGains`;
    ``slot_centred``: Ψ at ``(q_i − r_i; q_L)`` (default) or ``(q_i; q_L + r_i)``.
    """

    def _split(self, observation: NDArray):
        """``(q, ν, q_d, ν_d, ν̇_d)`` of the tracker: the follower against q_L + r_i with ν_L, ν̇_L."""
        q, nu = _pose_and_velocity(observation)
        leader_q, leader_nu, offsets = _leader_state(observation, q)
        if self.slot_centred:
            q, target = q - offsets, leader_q
        else:
            target = formation_target(leader_q, offsets)
        return q, nu, target, leader_nu, leader_acceleration(observation)


def _with_moved_leader(observation: NDArray, own: NDArray, q: NDArray, q1: NDArray, policy: Any) -> NDArray:
    """``[own, (ν̇_L), leader block]`` with the leader moved over one period as a frame with its observed velocity
    and acceleration (0 without ``"leader_state"``), relative to the follower's new pose ``q1``."""
    obs = np.asarray(observation, dtype=np.float64)
    relative, leader_nu, offsets = formation_v0.split_leader_block(obs)
    communicated = policy.follower_observation == "leader_state"
    acceleration = leader_acceleration(obs) if communicated else np.zeros_like(leader_nu)
    leader_q = q + relative
    leader_q1, leader_nu1 = advance_moving_frame(
        leader_q, leader_nu, acceleration, policy.params, policy.dt, policy.substeps
    )
    delta = leader_q1 - q1
    block = np.concatenate(
        [delta[..., :2], np.cos(delta[..., 2:3]), np.sin(delta[..., 2:3]), leader_nu1, offsets[..., :2]], axis=-1
    )
    parts = [own, acceleration, block] if communicated else [own, block]
    return np.concatenate(parts, axis=-1)


def _formation_base(env: Any) -> FormationParallelEnv:
    """The :class:`FormationParallelEnv` inside ``env`` (parallel env, AEC conversion or wrappers)."""
    base = env
    for _ in range(16):
        if isinstance(base, FormationParallelEnv):
            return base
        inner = getattr(base, "unwrapped", base)
        base = inner if inner is not base else getattr(base, "env", None)
        if base is None:
            break
    raise TypeError(f"expected a pbc_envs.formation_v0 env, got {type(env).__name__}")


#: The laws that need ``follower_observation="leader_state"``, with their followers' class.
_LEADER_STATE_LAWS: dict[str, type[_LeaderStateFollower]] = {
    "leader-tracking": LeaderTrackingFollower,
    "leader-pose-tracking": LeaderPoseTrackingFollower,
}


class PBCFormation:
    """The paper's formation controller: the leader's stabilizer/tracker and the followers' laws.

    Args:
        mode: ``"stabilize"`` or ``"track"``.
        params: Nominal robot parameters (all robots).
        action_limits: u at action ±1 (N, N·m).
        stabilizer_gains: Gains of the leader's and followers' stabilizers (paper defaults).
        tracker_gains: Gains of the leader's and followers' trackers (paper defaults).
        nominal_damping: R22 diagonal the laws compensate (default 0).
        slot_centred: Followers evaluate Ψ centred on their slot (default) or on the world origin
            (:func:`follower_coordinates`).
        follower_gains: Gains of the followers' law (default: the leader's ``stabilizer_gains`` /
            ``tracker_gains``; for ``"leader-tracking"`` :class:`PositionTrackingGains` (its defaults), for
            ``"leader-pose-tracking"`` :class:`TrackerGains` (default ``tracker_gains``)).
        follower_law: ``"paper"`` (default: (28) in stabilize mode, the tracker on the shifted reference in track
            mode), ``"leader-tracking"`` (the follower's position tracks the leader's actual trajectory shifted by
            r_i and converges to it, :mod:`baselines.pbc_position_follower`) or ``"leader-pose-tracking"`` (the
            tracker on that shifted pose trajectory); both need ``follower_observation="leader_state"``.
        follower_observation: What the env's follower observations hold (the env argument of that name).

    Example:
        >>> from pbc_envs import formation_v0
        >>> env = formation_v0.parallel_env(mode="track", dt=0.01)
        >>> obs, infos = env.reset(seed=0)
        >>> policy = PBCFormation.for_env(env)
        >>> obs, rewards, terms, truncs, infos = env.step(policy.act(obs))
    """

    def __init__(
        self,
        mode: str = "stabilize",
        params: RobotParams | None = None,
        action_limits: tuple[float, float] = ACTION_LIMITS,
        stabilizer_gains: StabilizerGains | None = None,
        tracker_gains: TrackerGains | None = None,
        nominal_damping: ArrayLike = 0.0,
        slot_centred: bool = True,
        follower_gains: StabilizerGains | TrackerGains | PositionTrackingGains | None = None,
        follower_law: str = "paper",
        follower_observation: str = "relative_pose",
    ) -> None:
        formation_v0.check_mode(mode)
        if follower_law not in FOLLOWER_LAWS:
            raise ValueError(f"follower_law must be one of {FOLLOWER_LAWS}, got {follower_law!r}")
        if follower_law in _LEADER_STATE_LAWS and follower_observation != "leader_state":
            raise ValueError(
                f"follower_law={follower_law!r} needs the leader's acceleration in the follower observations: build "
                "the env with formation_v0.parallel_env(..., follower_observation='leader_state') (this one has "
                f"follower_observation={follower_observation!r})"
            )
        self.mode = mode
        self.follower_law = follower_law
        self.follower_observation = follower_observation
        if mode == "stabilize":
            stabilizer = stabilizer_gains if stabilizer_gains is not None else StabilizerGains()
            follower = follower_gains if follower_gains is not None else stabilizer
            self.leader: ObservationPolicy = PBCStabilizer(params, action_limits, stabilizer, nominal_damping)
            if follower_law == "paper":
                self.follower: ObservationPolicy = FollowerStabilizer(
                    params, action_limits, follower, nominal_damping, slot_centred, follower_observation
                )
        else:
            tracker = tracker_gains if tracker_gains is not None else TrackerGains()
            follower = follower_gains if follower_gains is not None else tracker
            self.leader = PBCTracker(params, action_limits, tracker, nominal_damping)
            if follower_law == "paper":
                self.follower = FollowerTracker(
                    params, action_limits, follower, nominal_damping, slot_centred, follower_observation
                )
        if follower_law in _LEADER_STATE_LAWS:
            law = _LEADER_STATE_LAWS[follower_law]
            if follower_gains is not None and not isinstance(follower_gains, law.gains_class):
                raise TypeError(
                    f"follower_gains of follower_law={follower_law!r} must be {law.gains_class.__name__}, "
                    f"got {type(follower_gains).__name__}"
                )
            if follower_gains is None and follower_law == "leader-pose-tracking":
                follower_gains = tracker_gains
            self.follower = law(mode, params, action_limits, follower_gains, nominal_damping, slot_centred)

    @classmethod
    def for_env(
        cls,
        env: Any,
        stabilizer_gains: StabilizerGains | None = None,
        tracker_gains: TrackerGains | None = None,
        slot_centred: bool = True,
        gains: str | None = None,
        follower_gains: StabilizerGains | TrackerGains | PositionTrackingGains | None = None,
        follower_law: str = "paper",
        sampled_data: bool = False,
        avoidance: bool = False,
        avoidance_gains: AvoidanceGains | None = None,
        leader_avoidance: bool = False,
    ) -> PBCFormation:
        """Build from a formation env: its mode, nominal parameters, action limits, phase frequency and follower
        observations (the ``"leader-*"`` laws refuse an env without ``follower_observation=
        "leader_state"``, naming that argument). ``sampled_data=True``: every law in its sampled-data form
        (:mod:`baselines.sampled_data`) at the env's dt and substeps, the trackers following the env's reference.

        ``gains="paper"`` or ``"tuned"`` picks a preset for every law at once (it overrides the other gains): the
        leader runs the single-robot preset (:meth:`PBCStabilizer.preset`, :meth:`PBCTracker.preset`); the
        stabilizing followers run the ``"formation_stabilizer"`` preset (searched on the formation, with the
        leader on the tuned stabilizer), the tracking followers the tracker's (their loop is the tracker's on a
        shifted reference), the leader-pose-tracking followers the tracker's preset too, the leader-tracking followers
        their law's defaults (not a law of the paper: both presets use them).

        ``avoidance=True`` (a :mod:`pbc_envs.formation_v1` env with ``follower_observation="leader_state"``): the
        followers run :class:`baselines.pbc_avoidance.AvoidanceFollower`, the leader-tracking law with barrier
        potentials of the sensed robots and obstacles (``avoidance_gains``, default
        :class:`~baselines.pbc_avoidance.AvoidanceGains`; its δ must not exceed the env's ``sensing_radius``), on
        the full v1 observation; ``follower_law`` must be ``"paper"`` (the default, replaced) or
        ``"leader-tracking"``, and ``sampled_data`` is refused (the law is emulated at the env's dt).

        ``leader_avoidance=True`` (only with ``avoidance=True``; default False: the leader on its PBC, which avoids
        nothing): the leader runs :class:`baselines.pbc_avoidance.AvoidanceLeader` instead, the same avoidance law
        with the reference point (track) or the origin (stabilize) as its target and the env's static obstacles
        (its ``obstacle_array``, read at every call) as its bodies, on the same ``avoidance_gains``; ``gains``,
        ``stabilizer_gains`` and ``tracker_gains`` then set nothing of the leader.
        """
        base = _formation_base(env)
        if not isinstance(leader_avoidance, bool):
            raise TypeError(f"leader_avoidance must be a bool, got {leader_avoidance!r}")
        if leader_avoidance and not avoidance:
            raise ValueError(
                "leader_avoidance=True needs avoidance=True (the leader runs the avoidance followers' law on the "
                "obstacles; the followers must avoid the leader)"
            )
        if avoidance:
            policy = cls._avoiding(
                base, stabilizer_gains, tracker_gains, gains, follower_law, sampled_data, avoidance_gains
            )
            if leader_avoidance:
                policy.leader = AvoidanceLeader(
                    base.mode,
                    functools.partial(getattr, base, "obstacle_array"),
                    float(base.robot_radii[0]),
                    base.nominal_params,
                    tuple(base.action_limits),
                    policy.follower.gains,
                    base.nominal_damping,
                )
            return policy
        if gains is not None:
            stabilizer_gains, tracker_gains = PBCStabilizer.preset(gains), PBCTracker.preset(gains)
            follower_gains = (
                preset_gains(StabilizerGains, "formation_stabilizer", gains)
                if base.mode == "stabilize" and follower_law == "paper"
                else None
            )
        stabilizer_gains = matched_phase_gains(stabilizer_gains, base.phase_frequency)
        if isinstance(follower_gains, StabilizerGains):
            follower_gains = matched_phase_gains(follower_gains, base.phase_frequency)
        policy = cls(
            base.mode,
            base.nominal_params,
            tuple(base.action_limits),
            stabilizer_gains,
            tracker_gains,
            base.nominal_damping,
            slot_centred=slot_centred,
            follower_gains=follower_gains,
            follower_law=follower_law,
            follower_observation=base.follower_observation,
        )
        if sampled_data:
            for law in (policy.leader, policy.follower):
                law.sampled_data, law.dt, law.substeps = True, base.config.dt, base.config.substeps
                if isinstance(law, PBCTracker | FollowerTracker):
                    law.reference = base.reference
        return policy

    @classmethod
    def _avoiding(cls, base, stabilizer_gains, tracker_gains, gains, follower_law, sampled_data, avoidance_gains):
        """``for_env(..., avoidance=True)``: the leader's law as usual, the followers :class:`AvoidanceFollower`."""
        if not isinstance(base, formation_v1.FormationV1ParallelEnv):
            raise TypeError(
                f"avoidance=True needs a pbc_envs.formation_v1 env (bodies, sensing), got {type(base).__name__}"
            )
        if base.follower_observation != "leader_state":
            raise ValueError(
                "avoidance=True needs the leader's acceleration: build the env with "
                "formation_v1.parallel_env(..., follower_observation='leader_state') "
                f"(got {base.follower_observation!r})"
            )
        if follower_law not in ("paper", "leader-tracking"):
            raise ValueError(
                f"avoidance=True replaces the follower law by the avoidance follower (built on 'leader-tracking'); "
                f"follower_law must be 'paper' (default) or 'leader-tracking', got {follower_law!r}"
            )
        if sampled_data:
            raise ValueError("avoidance=True has no sampled-data form: the law is emulated at the env's dt")
        if avoidance_gains is not None and not isinstance(avoidance_gains, AvoidanceGains):
            raise TypeError(f"avoidance_gains must be AvoidanceGains, got {type(avoidance_gains).__name__}")
        avoidance_gains = avoidance_gains if avoidance_gains is not None else AvoidanceGains()
        if avoidance_gains.detection_distance > base.sensing_radius:
            raise ValueError(
                f"avoidance_gains.detection_distance ({avoidance_gains.detection_distance} m) must not exceed "
                f"the env's sensing_radius ({base.sensing_radius} m): beyond it a barrier would switch on at the edge"
            )
        if avoidance_gains.braking_deceleration is not None and avoidance_gains.braking_range > base.sensing_radius:
            raise ValueError(
                f"avoidance_gains.braking_range ({avoidance_gains.braking_range} m) must not exceed the env's "
                f"sensing_radius ({base.sensing_radius} m): beyond it the braking governor would switch on at the edge"
            )
        if gains is not None:
            stabilizer_gains, tracker_gains = PBCStabilizer.preset(gains), PBCTracker.preset(gains)
        policy = cls(
            base.mode,
            base.nominal_params,
            tuple(base.action_limits),
            matched_phase_gains(stabilizer_gains, base.phase_frequency),
            tracker_gains,
            base.nominal_damping,
            follower_law="leader-tracking",
            follower_observation="leader_state",
        )
        policy.follower = AvoidanceFollower(  # type: ignore[assignment]
            base.mode,
            base.max_neighbours,
            base.max_obstacles,
            base.nominal_params,
            tuple(base.action_limits),
            avoidance_gains,
            base.nominal_damping,
        )
        return policy

    def act(self, observations: dict[str, ArrayLike]) -> dict[str, NDArray[np.float32]]:
        """Normalized actions for every agent in ``observations`` (dict agent -> float32 (2,))."""
        names = [name for name in observations if name != LEADER]
        actions: dict[str, NDArray[np.float32]] = {}
        if LEADER in observations:
            actions[LEADER] = self.leader.predict(observations[LEADER])[0]
        if names:
            batch, _ = self.follower.predict(np.stack([np.asarray(observations[name]) for name in names]))
            actions.update(zip(names, batch, strict=True))
        return actions

    def predict(
        self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[NDArray[np.float32], Any]:
        """SB3-style ``predict`` of the follower law for one follower observation or a batch."""
        return self.follower.predict(observation, state, episode_start, deterministic)

    def passive_output(self, observation: ArrayLike) -> NDArray[np.float64]:
        """Passive output ȳ of the follower law for one follower observation (2,) or a batch (N, 2)."""
        return self.follower.passive_output(observation)

    @property
    def action_limits(self) -> NDArray[np.float64]:
        """u at action ±1 (N, N·m), as the follower law's."""
        return self.follower.action_limits

    def storage(self, observations: dict[str, ArrayLike]) -> dict[str, float]:
        """Closed-loop storage Ĥ of every agent in ``observations`` (from float32 observations)."""
        out = {}
        for name, obs in observations.items():
            policy = self.leader if name == LEADER else self.follower
            out[name] = float(policy.storage_function(obs))
        return out
