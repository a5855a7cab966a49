r"""Leader–follower formation of differential-drive robots as a PettingZoo parallel env (paper IV.B, IV.D).

One leader and ``n_followers`` followers share one plant model (:mod:`pbc_envs.dynamics`); all robots are
integrated together in one ``(n_robots, 5)`` array by the task layer's fused step (:mod:`pbc_envs.robot_tasks`)
(the RK4 of :func:`pbc_envs.dynamics.rk4_step`, also used by the single-robot envs). The formation
objective (paper (27)/(30) with the sign erratum 4 of docs/errata.md) is

.. math::

    q_i(t) - q_L(t) - r_i \to 0, \qquad r_i = [r_{i,x}, r_{i,y}, 0],

with world-frame offsets r_i whose relative heading must be 0 (otherwise the shifted reference
:math:`q_d + r_i` would violate the nonholonomic constraint (29)). In ``mode="stabilize"`` the leader goes
to the origin (Fig. 3); in ``mode="track"`` it follows a reference (default: the paper's circle, Figs. 7–8).

Usage::

    from pbc_envs import formation_v0
    env = formation_v0.parallel_env(mode="track", dt=0.01)   # PettingZoo ParallelEnv
    aec = formation_v0.env(mode="track")                      # AEC, through PettingZoo's parallel_to_aec

Agents: ``"leader"``, ``"follower_0"``, …, ``"follower_{n-1}"`` (with ``scripted_leader=<policy>``, e.g. the
leader law ``PBCFormation.for_env(env).leader`` of ``baselines``, the leader is driven inside the env and only the
followers are agents; the env does not import the controllers). Every agent acts with
``Box(-1, 1, (2,), float32)``, scaled to ``u = a ⊙ action_limits`` (N, N·m) as in the single-robot envs.

## Observations (float32, finite bounds, clipped to them)

Leader: exactly the single-robot observation of its task, so :class:`baselines.PBCStabilizer` and
:class:`baselines.PBCTracker` act on it unchanged (stabilize: 8 entries; track: 20).

Follower i: its own task block followed by a leader block:

| Entries | Stabilize (16) | Track (28) |
|---|---|---|
| own block | ``[x, y, cos θ, sin θ, v, ω, sin wt, cos wt]`` (0–7) | the track observation (0–19) against the |
|           |                                                      | leader's reference shifted by r_i,       |
|           |                                                      | ``q_d + r_i`` with ν_d, ν̇_d and the      |
|           |                                                      | errors to it (``DiffDriveTrack-v2``)     |
| leader block | ``[Δx, Δy, cos Δθ, sin Δθ, v_L, ω_L, r_x, r_y]`` (8–15) | same (20–27) |

with ``Δ = q_L − q_i`` in the world frame (so the follower's target is ``q_i + Δ + r_i``). Bounds: positions
± ``arena_size``, relative positions ± 2 ``arena_size``, offsets ± ``arena_size``, velocities
± ``velocity_limits``, reference accelerations ± ``velocity_limits / dt``, unit-circle entries ± 1.

What a follower observes of the leader is the argument ``follower_observation``:

* ``"relative_pose"`` (default, the paper's information): the leader block above (relative pose, the leader's
  velocity, the follower's offset) — 16 / 28 entries;
* ``"leader_state"``: as if the leader communicated its motion, the block is preceded by the leader's body
  acceleration ``[v̇_L, ω̇_L]`` (m/s², rad/s², bounds ± ``velocity_limits / dt``): the plant equation at the
  leader's current state under the input it applied in the last control period (0 at reset) — 18 / 30 entries,
  ``[own block, v̇_L, ω̇_L, leader block]`` (the leader block stays last). The follower law
  ``PBCFormation.for_env(env, follower_law="leader-tracking")`` needs it (the leader's velocity and
  acceleration are its feed-forward).

## Rewards (per agent, per step)

Every reward is ``1 − tanh(c / b)`` of a step cost c (b = ``cost_bound``, 10), as in the single-robot envs
(reward v2): one unit for being alive minus the saturated cost, so ``0 ≤ r ≤ 1`` in every step:

* leader: ``c = |p_L − p*|² + 2 w_θ (1 − cos(θ_L − θ*)) + w_u |a_L|²`` with ``q* = 0`` (stabilize) or
  ``q* = q_d(t)`` (track) — the single-robot reward;
* follower i: ``c = |p_i − p_L − r_i|² + 2 w_θ (1 − cos(θ_i − θ_L)) + w_u |a_i|²`` — formation error plus effort;
* a failure of any robot ends the episode for all: every agent's reward of that step is 0 and it forfeits the
  ``max_cycles − k`` steps left (:func:`pbc_envs.tasks.forfeit_on_failure`): no agent earns more by ending the
  episode than by surviving, and no step is worth more than 1.

## Episode end

All agents terminate together when any robot's state is non-finite (the last finite state is kept), leaves
the arena or exceeds a speed bound (``info["diverged"|"out_of_arena"|"speed_limit"]`` of that robot). All are
truncated after ``max_cycles`` steps (default: ``episode_seconds`` / dt, 60 s) or, in track mode, when a reward
target (the leader's q_d(t), a follower's q_L + r_i) leaves the arena (``info["target_out_of_arena"]``). As in
PettingZoo, an agent is never both terminated and truncated; a failure forfeits the steps left to
``max_cycles``.

## Starting state

``reset(seed, options={"states": {agent: [x, y, θ, v, ω], ...}})`` sets the given robots exactly (the scripted
leader may be given too); the others are sampled: the leader uniformly around its target at t = 0 (position
± ``init_position_range``, heading ± ``init_heading_range``, velocities ± ``init_velocity_range``), each
follower the same way around ``q_L(0) + r_i``. All robots draw from the env's one generator: every robot's start
(a given state still takes its draw, so the other robots start the same with or without it), then every robot's
plant, then every robot's control delay. Any other ``options`` key raises ``ValueError``, except
``"options"``, which PettingZoo's API test passes. :data:`PAPER_INITIAL_STATES` are the documented starts of
the paper scenarios (the paper does not state them).

## Infos

Per agent: ``"state"`` (float64 (5,), θ not wrapped), ``"time"`` (s), ``"energy"`` (plant H, J), ``"target"``
(the pose q* it is rewarded for, (3,)), ``"pose_error"`` (|p − p*|, m), ``"heading_error"`` (wrapped, rad) and
the failure flags; followers also carry ``"formation_error"`` (= pose_error, |p_i − p_L − r_i|, m) and the
leader ``"max_formation_error"`` (m).

## Version history

The module keeps PettingZoo's ``_v0`` name (other code imports ``formation_v0``); changes of the reward are
versioned in ``metadata["reward_version"]``.

* reward v2: ``1 − tanh(c / b)`` per agent and step, a failure forfeits the steps left (the single-robot envs'
  v2); before, ``−b tanh(c / b)`` with every agent charged ``b · (max_cycles − k)`` in the failing step.
* reward v1: initial release.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec, parallel_to_aec_wrapper

from pbc_envs import _kernels, dynamics, perturbations, tasks, validation
from pbc_envs.envs.base import RenderMixin, check_render_mode
from pbc_envs.references import Reference
from pbc_envs.rendering import PathBuffer
from pbc_envs.robot_tasks import ControllerModel, StabilizeTask, TrackTask, sample_pose_states

__all__ = [
    "FormationParallelEnv",
    "parallel_env",
    "env",
    "raw_env",
    "LEADER",
    "MODES",
    "PAPER_OFFSETS",
    "PAPER_INITIAL_STATES",
    "LEADER_BLOCK_DIM",
    "check_mode",
    "follower_names",
    "validate_offsets",
    "leader_block",
    "split_leader_block",
    "FOLLOWER_OBSERVATIONS",
    "LEADER_ACCELERATION_DIM",
    "leader_acceleration",
    "follower_tail",
    "own_blocks",
    "target_errors",
    "episode_outcome",
]

LEADER = "leader"
_FLOAT32_MAX = float(np.finfo(np.float32).max)
MODES = ("stabilize", "track")
#: Entries of the leader block at the end of every follower observation.
LEADER_BLOCK_DIM = 8
#: What a follower observes of the leader (argument ``follower_observation``; see the module docstring).
FOLLOWER_OBSERVATIONS = ("relative_pose", "leader_state")
#: Entries of the leader's acceleration ``[v̇_L, ω̇_L]`` before the leader block (``"leader_state"`` only).
LEADER_ACCELERATION_DIM = 2

#: The paper's relative poses r_i (Section IV.B: Fig. 3; Section IV.D: Figs. 7–8).
PAPER_OFFSETS: dict[str, tuple[tuple[float, float, float], ...]] = {
    "stabilize": ((-2.0, -2.0, 0.0), (2.0, 2.0, 0.0)),
    "track": ((-3.0, -3.0, 0.0), (3.0, -3.0, 0.0)),
}

#: Documented starting states of the paper scenarios (not given in the paper). Stabilize: the leader starts
#: at the single-robot Fig. 2 pose; track: the leader at the Figs. 5–6 start, the followers away from their
#: slots so the formation has to form.
PAPER_INITIAL_STATES: dict[str, dict[str, tuple[float, ...]]] = {
    "stabilize": {
        LEADER: (1.0, 1.0, math.pi / 4, 0.0, 0.0),
        "follower_0": (-2.0, 0.5, 0.0, 0.0, 0.0),
        "follower_1": (2.0, 1.5, 0.0, 0.0, 0.0),
    },
    "track": {
        LEADER: (0.0, 0.0, 0.0, 0.0, 0.0),
        "follower_0": (-3.0, -1.0, 0.0, 0.0, 0.0),
        "follower_1": (2.0, -1.5, 0.0, 0.0, 0.0),
    },
}


def check_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`MODES`, else a ``ValueError`` naming them (the env's and its laws' check)."""
    if not isinstance(mode, str) or mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    return mode


def follower_names(n_followers: int) -> list[str]:
    """``["follower_0", …, "follower_{n-1}"]``."""
    return [f"follower_{index}" for index in range(n_followers)]


def validate_offsets(offsets: ArrayLike, arena_size: float = math.inf) -> NDArray[np.float64]:
    """Return offsets as an ``(n, 3)`` float array ``[r_x, r_y, 0]``; rows may be given as ``(r_x, r_y)``.

    Raises:
        ValueError: Non-numeric, wrong shape, non-finite, position beyond ``arena_size`` or a non-zero
            relative heading (the shifted reference would violate constraint (29)).
    """
    array = validation.real_array(offsets, "offsets", "a sequence of (r_x, r_y[, 0]) rows")
    if array.ndim != 2 or not 1 <= array.shape[0] <= validation.MAX_ROBOTS or array.shape[1] not in (2, 3):
        raise ValueError(
            f"offsets must have shape (n_followers, 2) or (n_followers, 3), 1 <= n <= {validation.MAX_ROBOTS}, "
            f"got {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"offsets must be finite, got {array.tolist()!r}")
    if array.shape[1] == 2:
        array = np.concatenate([array, np.zeros((array.shape[0], 1))], axis=1)
    if np.any(array[:, 2] != 0.0):
        raise ValueError(
            "offsets must have relative heading 0 (third entry): a heading offset makes the shifted reference "
            f"q_d + r_i violate the nonholonomic constraint (29); got {array.tolist()!r}"
        )
    if np.max(np.abs(array[:, :2])) > arena_size:
        raise ValueError(f"offsets must satisfy |r_x|, |r_y| <= arena_size = {arena_size}, got {array.tolist()!r}")
    return array


def leader_block(follower_states: NDArray, leader_state: NDArray, offsets: NDArray) -> NDArray[np.float64]:
    """``[Δx, Δy, cos Δθ, sin Δθ, v_L, ω_L, r_x, r_y]`` per follower, Δ = q_L − q_i (world frame), (..., n, 8).

    Batched over any leading axes: ``follower_states`` (..., n, 5), ``leader_state`` (..., 5) (one leader per
    formation), ``offsets`` (n, 3)."""
    block = np.empty(follower_states.shape[:-1] + (LEADER_BLOCK_DIM,))
    leader = leader_state[..., None, :]
    block[..., :3] = leader[..., :3] - follower_states[..., :3]
    block[..., 3] = np.sin(block[..., 2])
    block[..., 2] = np.cos(block[..., 2])
    block[..., 4:6] = leader[..., 3:5]
    block[..., 6:8] = offsets[:, :2]
    return block


def follower_tail(
    states: NDArray,
    offsets: NDArray,
    leader_accelerations: NDArray | None,
    low: NDArray,
    high: NDArray,
) -> NDArray[np.float32]:
    """What every follower observes of its leader (float32, (..., n_followers, 8) or (..., n_followers, 10)):
    ``[v̇_L, ω̇_L]`` (``leader_accelerations`` (..., 2); None for ``"relative_pose"``) then the
    :func:`leader_block`, clipped to ``[low, high]``.

    ``states`` (..., n_robots, state_dim), leader first; batched over any leading axes (one formation each)."""
    block = leader_block(states[..., 1:, :], states[..., 0, :], offsets)
    if leader_accelerations is not None:
        shape = block.shape[:-1] + (LEADER_ACCELERATION_DIM,)
        accelerations = np.broadcast_to(leader_accelerations[..., None, :], shape)
        block = np.concatenate([accelerations, block], axis=-1)
    block = np.minimum(np.maximum(block, low, out=block), high, out=block)
    return block.astype(np.float32)


def own_blocks(
    task: StabilizeTask | TrackTask,
    states: NDArray,
    steps: NDArray,
    offsets: NDArray,
    low: NDArray,
    high: NDArray,
) -> NDArray[np.float32]:
    """Every robot's task block of F formations, float32 (F, n_robots, obs_dim), clipped to ``[low, high]``, without
    sensor noise: the mode's observation of each robot against its own target (the leader's; a follower's shifted
    by its offset r_i in track mode).

    Args:
        task: The formation's task (every robot runs it). states: (F, n_robots, state_dim), leader first.
        steps: (F,) each formation's step count (its time is ``steps · dt``). offsets: (n_followers, 3).
    """
    n_formations, n_robots = states.shape[:2]
    flat = states.reshape(n_formations * n_robots, states.shape[-1])
    if not isinstance(task, TrackTask):
        return task.observe(flat, np.repeat(steps, n_robots), low, high).reshape(n_formations, n_robots, -1)
    pose, velocity, acceleration, _ = task.reference_rows(steps)
    targets = np.empty((n_formations, n_robots, 3))
    targets[:] = pose[:, None, :]
    targets[:, 1:] += offsets
    velocities = np.repeat(velocity, n_robots, axis=0)
    accelerations = np.repeat(acceleration, n_robots, axis=0)
    own = task.observe_against(flat, targets.reshape(-1, 3), velocities, accelerations, low, high)
    return own.reshape(n_formations, n_robots, -1)


def target_errors(states: NDArray, targets: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(|p − p*|, wrap(θ − θ*))`` of states (..., state_dim) against their reward targets (..., 3) (m, rad)."""
    errors = np.hypot(states[..., 0] - targets[..., 0], states[..., 1] - targets[..., 1])
    return errors, tasks.wrap_angle(states[..., 2] - targets[..., 2])


def episode_outcome(
    rewards: NDArray,
    failed: NDArray,
    targets: NDArray,
    steps: NDArray,
    max_cycles: int,
    arena_size: float,
    track: bool,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """How a step ends F formations: ``(rewards (F, n_robots), terminated (F,), truncated (F,),
    target_out_of_arena (F,))``.

    A failure of any robot terminates its formation (every robot's reward of the step 0,
    :func:`pbc_envs.tasks.forfeit_on_failure`); a formation is truncated after ``max_cycles`` steps or, in track
    mode, when a reward target leaves the arena (``truncated`` is not masked by ``terminated`` here).

    Args:
        rewards: (F, n_robots) the transition's rewards. failed: (F, n_robots) its ``terminated`` flags.
        targets: (F, n_robots, 3) the reward targets. steps: (F,) step counts after the step.
    """
    terminated: NDArray[np.bool_] = np.asarray(failed.any(axis=-1))
    rewards = tasks.forfeit_on_failure(rewards, np.broadcast_to(terminated[..., None], rewards.shape))
    truncated: NDArray[np.bool_] = np.asarray(steps >= max_cycles)
    if track:
        target_out: NDArray[np.bool_] = np.abs(targets[..., :2]).max(axis=(-2, -1)) > arena_size
        truncated = truncated | target_out
    else:
        target_out = np.zeros(terminated.shape, dtype=np.bool_)
    return rewards, terminated, truncated, target_out


def split_leader_block(observation: ArrayLike):
    """Inverse of :func:`leader_block` from the last 8 entries: ``(Δq, ν_L, r)``, Δθ in (−π, π]."""
    obs = np.asarray(observation, dtype=np.float64)[..., -LEADER_BLOCK_DIM:]
    relative = obs[..., 0:3].copy()  # [Δx, Δy, ·], then Δθ over cos Δθ (np.stack's result, without its overhead)
    relative[..., 2] = np.arctan2(obs[..., 3], obs[..., 2])
    offsets = np.zeros(obs.shape[:-1] + (3,))  # [r_x, r_y, 0]
    offsets[..., :2] = obs[..., 6:8]
    return relative, obs[..., 4:6], offsets


def leader_acceleration(observation: ArrayLike) -> NDArray[np.float64]:
    """``[v̇_L, ω̇_L]`` of a ``follower_observation="leader_state"`` follower observation (the 2 entries before the
    leader block), float64 (..., 2)."""
    obs = np.asarray(observation, dtype=np.float64)
    end = obs.shape[-1] - LEADER_BLOCK_DIM
    return obs[..., end - LEADER_ACCELERATION_DIM : end]


class _PolicyActor:
    """A policy's deterministic ``predict`` as an obs -> action map (a class, so the env stays picklable)."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def __call__(self, observation: NDArray[np.float32]) -> ArrayLike:
        return self.policy.predict(observation, deterministic=True)[0]


def _leader_actor(scripted_leader: Any) -> Callable[[NDArray[np.float32]], ArrayLike] | None:
    """The scripted leader's obs -> action map: a policy's deterministic ``predict`` or the callable itself."""
    if scripted_leader is False:
        return None
    if hasattr(scripted_leader, "predict"):
        return _PolicyActor(scripted_leader)
    if callable(scripted_leader) and scripted_leader is not True:
        return scripted_leader
    raise ValueError(
        "scripted_leader must be False, a policy with predict(obs) (e.g. baselines.PBCTracker()) or a callable "
        f"obs -> action (pbc_envs does not import the controllers, so True is not accepted), got {scripted_leader!r}"
    )


class FormationParallelEnv(RenderMixin, ControllerModel, ParallelEnv):
    """Leader–follower formation (stabilize or track) of differential-drive robots; see the module docstring.

    Every robot runs the task of the mode (:class:`~pbc_envs.robot_tasks.StabilizeTask` or
    :class:`~pbc_envs.robot_tasks.TrackTask`, the single-robot envs' task objects): the same plant, limits,
    reward equations and perturbations, with the followers' targets shifted to the leader's pose plus r_i.

    Args (all keyword-only; an unknown one raises ``TypeError``):
        mode: ``"stabilize"`` (leader to the origin, Fig. 3) or ``"track"`` (leader on ``reference``, Figs. 7–8).
        n_followers: Number of followers (default: ``len(offsets)``, 2 with the paper offsets).
        offsets: Relative poses r_i, rows ``(r_x, r_y[, 0])`` in m (default: :data:`PAPER_OFFSETS` [mode]).
        max_cycles: Steps per episode (default: ``episode_seconds`` / dt, 60 s).
        phase_frequency: w of the stabilization time phase (rad/s), default 1.
        reference: ``"circle"`` (default), ``"line"`` or a :class:`~pbc_envs.references.Reference` (track mode).
        init_position_range, init_heading_range, init_velocity_range: Random start spread (m, rad, m/s & rad/s);
            defaults (2, π, 0) in stabilize mode and (1, π/4, 0) in track mode, as the single-robot envs.
        scripted_leader: ``False`` (the leader is an agent), a policy with SB3's ``predict`` (e.g.
            ``baselines.PBCTracker()``; its deterministic action drives the leader) or a callable mapping the
            leader's observation (float32 array) to its normalized action.
        follower_observation: ``"relative_pose"`` (default) or ``"leader_state"`` (the leader's acceleration
            too, as if communicated; see the module docstring).
        render_mode: ``None``, ``"rgb_array"`` (headless) or ``"human"``.
        **config: Every argument of the single-robot envs, with their meaning
            (:class:`~pbc_envs.robot_tasks.RobotTaskConfig`): ``dt``, ``substeps``, ``params``, ``nominal_params``,
            ``damping``, ``action_limits``, ``arena_size``, ``velocity_limits``, the reward weights and
            ``cost_bound``, ``episode_seconds``, and the perturbations ``observation_noise`` (std per entry of a
            robot's own task block, drawn per robot from the env's generator; the leader block is communicated
            and exact), ``control_delay`` (per robot) and ``randomization`` (one plant per robot per episode,
            drawn after the initial states).

    Input checks: every argument, ``reset`` option and action dict is checked before anything changes (a wrong
    type raises ``TypeError``, a bad value ``ValueError``, naming the argument, e.g. ``actions['leader']`` or
    ``options['states']``); a refused ``reset``/``step`` leaves the env as it was (a finished episode stays
    finished). Ranges as the single-robot envs (:mod:`pbc_envs.validation`), plus ``max_cycles`` in [1, 1e7].

    ``state()`` has a matching ``state_space`` (every robot's ``[x, y, θ, v, ω]``, leader first, float32). The
    reference (track mode) is evaluated in chunks as the episode reaches them, the drawn paths are kept only
    with a ``render_mode``, and the env can be copied and pickled, also after ``render()``.

    SuperSuit: with the leader as an agent (the default) the leader's observation space differs from the
    followers' (8 or 20 entries against 16 or 28), so wrappers that need one space for all agents (e.g.
    ``supersuit.pettingzoo_env_to_vec_env_v1`` for SB3) need ``supersuit.pad_observations_v0(env)`` first, or a
    ``scripted_leader`` (only followers act, all with the same spaces). Subprocess workers (SB3
    ``SubprocVecEnv``) must ``import pbc_envs`` (or ``from pbc_envs import formation_v0``) before building it.
    """

    metadata = {
        "render_modes": ["human", "rgb_array"],
        "name": "formation_v0",
        "reward_version": 2,
        "is_parallelizable": True,
        "render_fps": 20,
    }

    def __init__(
        self,
        *,
        mode: str = "stabilize",
        n_followers: int | None = None,
        offsets: ArrayLike | None = None,
        max_cycles: int | None = None,
        phase_frequency: float = 1.0,
        reference: str | Reference = "circle",
        init_position_range: float | None = None,
        init_heading_range: float | None = None,
        init_velocity_range: float = 0.0,
        scripted_leader: Any = False,
        follower_observation: str = "relative_pose",
        render_mode: str | None = None,
        **config: Any,
    ) -> None:
        self.mode = check_mode(mode)
        if not isinstance(follower_observation, str) or follower_observation not in FOLLOWER_OBSERVATIONS:
            raise ValueError(
                f"follower_observation must be one of {FOLLOWER_OBSERVATIONS}, got {follower_observation!r}"
            )
        self.follower_observation = follower_observation
        self._communicates_acceleration = follower_observation == "leader_state"
        self.phase_frequency = validation.check_positive(
            phase_frequency, "phase_frequency", "rad/s", maximum=validation.MAX_PHASE_FREQUENCY
        )
        starts: dict[str, Any] = {"init_position_range": init_position_range, "init_heading_range": init_heading_range}
        starts = {name: value for name, value in starts.items() if value is not None}  # else the task's defaults
        starts["init_velocity_range"] = init_velocity_range
        if mode == "stabilize":
            self.task: StabilizeTask | TrackTask = StabilizeTask(phase_frequency=phase_frequency, **starts, **config)
        else:
            self.task = TrackTask(reference=reference, **starts, **config)
        self.config = cfg = self.task.config
        self.reference = self.task.reference if isinstance(self.task, TrackTask) else None
        self.init_position_range = self.task.init_position_range
        self.init_heading_range = self.task.init_heading_range
        self.init_velocity_range = self.task.init_velocity_range
        if offsets is None:
            if n_followers is not None and n_followers != len(PAPER_OFFSETS[mode]):
                raise ValueError(
                    f"offsets must be given when n_followers != {len(PAPER_OFFSETS[mode])} (the paper's formation), "
                    f"got n_followers={n_followers!r}"
                )
            offsets = PAPER_OFFSETS[mode]
        self.offsets = validate_offsets(offsets, cfg.arena_size)
        if n_followers is not None and (
            validation.check_integer(n_followers, "n_followers", 1, validation.MAX_ROBOTS) != len(self.offsets)
        ):
            raise ValueError(
                f"n_followers must be an integer equal to the number of offsets ({len(self.offsets)}), "
                f"got {n_followers!r}"
            )
        self.n_followers = len(self.offsets)
        if max_cycles is None:
            max_cycles = cfg.episode_steps
        self.max_cycles = validation.check_integer(max_cycles, "max_cycles", 1, validation.MAX_EPISODE_STEPS, "steps")
        check_render_mode(render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self._leader_act = _leader_actor(scripted_leader)
        self.scripted_leader = self._leader_act is not None

        self.followers = follower_names(self.n_followers)
        self.robots = [LEADER, *self.followers]
        self.possible_agents = list(self.followers) if self.scripted_leader else list(self.robots)
        self.agents: list[str] = []
        self._robot_index = {name: index for index, name in enumerate(self.robots)}

        action_space = spaces.Box(-1.0, 1.0, (dynamics.ACTION_DIM,), np.float32)
        self._leader_low, self._leader_high = self.task.observation_low, self.task.observation_high
        self._follower_low, self._follower_high = self._follower_bounds()
        self._observation_spaces = {
            LEADER: spaces.Box(self._leader_low, self._leader_high, dtype=np.float32),
            **{name: spaces.Box(self._follower_low, self._follower_high, dtype=np.float32) for name in self.followers},
        }
        self._action_spaces = {name: action_space for name in self.robots}
        if self.scripted_leader:
            self._observation_spaces.pop(LEADER)
            self._action_spaces.pop(LEADER)
        self.observation_spaces = self._observation_spaces
        self.action_spaces = self._action_spaces
        # state(): every robot's [x, y, θ, v, ω] (then its slip and motor outputs with traction/actuator). θ is not
        # wrapped and a terminal state may lie beyond the arena and speed bounds, so the space is every finite float32
        # (state() clips to it: a no-op short of divergence).
        self.state_space = spaces.Box(-_FLOAT32_MAX, _FLOAT32_MAX, (len(self.robots) * cfg.state_dim,), np.float32)

        self._rng = np.random.default_rng()
        self.states = np.zeros((len(self.robots), cfg.state_dim))
        self.time = 0.0
        self._steps = 0
        #: Each robot's plant coefficients for the episode (None: the configured plant for all).
        self._coefficients: NDArray[np.float64] | None = None
        self._action_delay = perturbations.ActionDelay(cfg.control_delay, (len(self.robots), dynamics.ACTION_DIM))
        # The drawn paths, kept only with a render_mode (grown in chunks by PathBuffer).
        self._paths = PathBuffer(len(self.robots)) if render_mode is not None else None
        self._renderer = None
        self._agent_rows = np.array([self._robot_index[name] for name in self.possible_agents])
        extra = LEADER_BLOCK_DIM + (LEADER_ACCELERATION_DIM if self._communicates_acceleration else 0)
        self._block_low = self._follower_low[-extra:].astype(np.float64)
        self._block_high = self._follower_high[-extra:].astype(np.float64)
        #: The leader's [v̇, ω̇] under the input it applied last (communicated with ``"leader_state"``).
        self._leader_acceleration = np.zeros(dynamics.ACTION_DIM)
        self._unbounded = np.full(self._leader_low.shape, np.inf, dtype=np.float32)

    # --- spaces -----------------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    def _follower_bounds(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        size = self.config.arena_size
        v_max, omega_max = self.config.velocity_limits
        block = np.array([2 * size, 2 * size, 1.0, 1.0, v_max, omega_max, size, size], np.float32)
        if self._communicates_acceleration:
            dt = self.config.dt
            block = np.concatenate([np.array([v_max / dt, omega_max / dt], np.float32), block])
        return np.concatenate([self._leader_low, -block]), np.concatenate([self._leader_high, block])

    # --- task quantities ---------------------------------------------------------------------------
    def _reference_sample(self, step: int) -> tuple[NDArray, NDArray, NDArray]:
        """q_d, ν_d, ν̇_d at ``t = step·dt``, from the track task's chunked reference grid."""
        assert isinstance(self.task, TrackTask)
        pose, velocity, acceleration, _ = self.task.reference_rows(np.array([step]))
        return pose[0], velocity[0], acceleration[0]

    def leader_target(self, step: int | None = None) -> NDArray[np.float64]:
        """The leader's goal pose q* at step ``step`` (default: now): the origin or q_d(t)."""
        if self.mode == "stabilize":
            return np.zeros(3)
        return self._reference_sample(self._steps if step is None else step)[0].copy()

    def formation_targets(self, states: NDArray | None = None) -> NDArray[np.float64]:
        """q_L + r_i for every follower, (n_followers, 3)."""
        states = self.states if states is None else states
        return states[0, :3] + self.offsets

    def formation_errors(self, states: NDArray | None = None) -> NDArray[np.float64]:
        """|p_i − p_L − r_i| (m) for every follower, (n_followers,)."""
        states = self.states if states is None else states
        return np.hypot(*(states[1:, :2] - states[0, :2] - self.offsets[:, :2]).T)

    def _own_observations(self) -> NDArray[np.float32]:
        """Every robot's task block (n_robots, obs_dim): the mode's observation against its own target, with the
        task's sensor noise (drawn robot by robot from the env's generator) and box."""
        states, task = self.states, self.task
        low, high = (-self._unbounded, self._unbounded) if task.noisy else (self._leader_low, self._leader_high)
        own = own_blocks(task, states[None], np.array([self._steps]), self.offsets, low, high)[0]
        return task.perturb(own, [self._rng] * len(self.robots)) if task.noisy else own

    def _observations(self) -> dict[str, NDArray[np.float32]]:
        own = self._own_observations()
        accelerations = self._leader_acceleration if self._communicates_acceleration else None
        block = follower_tail(self.states, self.offsets, accelerations, self._block_low, self._block_high)
        follower_obs = np.concatenate([own[1:], block], axis=1)
        observations = dict(zip(self.followers, follower_obs, strict=True))
        if self.scripted_leader:
            self._leader_observation = own[0]
            return observations
        return {LEADER: own[0], **observations}

    def _infos(self, targets: NDArray, flags: NDArray | None = None, energies: NDArray | None = None):
        """Per-agent infos; ``flags`` (n_robots, 4) = [terminated, diverged, out_of_arena, speed_limit]."""
        states = self.states.copy()  # infos get views of this copy, never of the env's arrays
        errors, heading_errors = target_errors(states, targets)
        heading_errors = heading_errors.tolist()
        if energies is None:
            energies = self.task.energies(states, self._plant_rows(slice(None)))
        energies = energies.tolist()
        flag_rows = [[False] * 3] * len(self.robots) if flags is None else flags[:, 1:].tolist()
        max_error = float(errors[1:].max())
        errors = errors.tolist()
        infos: dict[str, dict[str, Any]] = {}
        first = 1 if self.scripted_leader else 0
        for index in range(first, len(self.robots)):
            diverged, out_of_arena, speed_limit = flag_rows[index]
            info = {
                "state": states[index],
                "time": self.time,
                "energy": energies[index],
                "target": targets[index],
                "pose_error": errors[index],
                "heading_error": heading_errors[index],
                "diverged": diverged,
                "out_of_arena": out_of_arena,
                "speed_limit": speed_limit,
            }
            if index == 0:
                info["max_formation_error"] = max_error
            else:
                info["formation_error"] = errors[index]
            infos[self.robots[index]] = info
        return infos

    def _reward_targets(self) -> NDArray[np.float64]:
        targets = np.empty((len(self.robots), 3))
        targets[0] = self.leader_target()
        targets[1:] = self.formation_targets()
        return targets

    def _plant_rows(self, rows: slice) -> NDArray[np.float64]:
        """The coefficient rows of robots ``rows`` (the configured plant's row when nothing is randomized)."""
        return self.config.transition_coefficients if self._coefficients is None else self._coefficients[rows]

    # --- PettingZoo API ----------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        # Everything is checked before anything changes (the generator included): a refused reset leaves the env
        # exactly as it was (a finished episode stays finished).
        seed = validation.check_seed(seed)
        given = self._given_states(options)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.time = 0.0
        self._steps = 0
        # Drawn from the env's generator in this order: the leader's start, each follower's around q_L(0) + r_i
        # (a given state replaces its draw), then each robot's plant and control delay.
        rng, task, n_robots = self._rng, self.task, len(self.robots)
        states = self._draw_states(rng, given)
        self.states = self.config.pad_states(states)
        self._coefficients = self._sample_coefficients(rng)
        self._action_delay.reset()
        self._action_delay.set_delays(task.sample_delays((rng,) * n_robots))
        self._leader_acceleration = self._leader_acceleration_under(np.zeros(dynamics.ACTION_DIM))
        if self._paths is not None:
            self._paths.reset(states[:, :2])
        self._place_scene(rng)
        observations = self._observations()
        infos = self._infos(self._reward_targets())
        if self.render_mode == "human":
            self.render()
        return observations, infos

    def _draw_states(self, rng: np.random.Generator, given: Mapping[str, NDArray]) -> NDArray[np.float64]:
        """Every robot's start (n_robots, 5): the leader around its target at t = 0, each follower around
        ``q_L(0)`` plus its start slot (:meth:`_start_slots`); a given state replaces its draw."""
        task = self.task
        spread = (task.init_position_range, task.init_heading_range, task.init_velocity_range)
        states = np.empty((len(self.robots), dynamics.STATE_DIM))
        states[0] = sample_pose_states((rng,), self.leader_target(0), *spread)[0]
        states[0] = given.get(LEADER, states[0])
        states[1:] = sample_pose_states((rng,) * self.n_followers, states[0, :3] + self._start_slots(), *spread)
        for index, name in enumerate(self.followers, start=1):
            states[index] = given.get(name, states[index])
        return states

    def _start_slots(self) -> NDArray[np.float64]:
        """Where the followers' random starts are centred relative to the leader's start: the offsets r_i."""
        return self.offsets

    def _sample_coefficients(self, rng: np.random.Generator) -> NDArray[np.float64] | None:
        """Every robot's plant coefficient rows for the episode (None: the configured plant for all)."""
        return self.task.sample_plants((rng,) * len(self.robots))[1]

    def _place_scene(self, rng: np.random.Generator) -> None:
        """What a reset draws after the starts, plants and delays, before the first observation (here nothing)."""

    def _given_states(self, options: Mapping[str, Any] | None) -> dict[str, NDArray[np.float64]]:
        # PettingZoo's API tests pass {"options": 1}; any other unknown key is a typo (e.g. the single env's "state").
        options = validation.reset_options(options, ("states",), ignored=("options",))
        if options.get("states") is None:
            return {}
        given = options["states"]
        if not isinstance(given, Mapping):
            raise validation.ArgumentTypeError(
                f"options['states'] must be a dict agent -> [x, y, theta, v, omega], got {given!r}"
            )
        unknown = [name for name in given if name not in self._robot_index]
        if unknown:
            raise ValueError(
                f"options['states'] has unknown agents {sorted(map(repr, unknown))}; robots are {self.robots}"
            )
        return {
            name: self.config.validate_state(value, f"options['states'][{name!r}]") for name, value in given.items()
        }

    def step(self, actions: Mapping[str, ArrayLike]):
        if not self.agents:
            raise RuntimeError("the episode is over (no live agents); call reset() first")
        if not isinstance(actions, Mapping):
            raise validation.ArgumentTypeError(
                f"actions must be a dict agent -> action (shape (2,)) for the live agents {self.agents}, "
                f"got {type(actions).__name__}"
            )
        if len(actions) != len(self.agents) or not all(name in actions for name in self.agents):
            unknown = sorted(repr(name) for name in actions if name not in self.agents)
            if unknown:
                raise ValueError(f"actions for unknown or finished agents {unknown}; live agents: {self.agents}")
            missing = [name for name in self.agents if name not in actions]
            raise ValueError(f"missing action for agent(s) {missing} in actions; every live agent must act")
        joint = np.empty((len(self.robots), dynamics.ACTION_DIM))
        for row, name in zip(self._agent_rows, self.agents, strict=True):
            action = actions[name]
            if type(action) is np.ndarray and action.shape == (dynamics.ACTION_DIM,) and action.dtype.kind == "f":
                joint[row] = action  # the common case, checked for finiteness below
            else:
                joint[row] = validation.validate_action(action, name=f"actions[{name!r}]")
        if not np.isfinite(joint).all():
            for name in self.agents:
                validation.validate_action(actions[name], name=f"actions[{name!r}]")  # raises for the non-finite one
        if self._leader_act is not None:
            joint[0] = validation.validate_action(
                self._leader_act(self._leader_observation), name="the scripted leader's action"
            )
        applied = self._action_delay.push(joint)

        # The task's fused step (RK4, failure flags, energy, reward; actions clipped there): the leader first, then
        # the followers, whose reward targets q_L + r_i need the leader's new pose.
        cfg = self.config
        self._steps += 1
        self.time = self._steps * cfg.dt
        targets = np.empty((len(self.robots), 3))
        targets[0] = self.leader_target()
        lead = cfg.transition(self.states[:1], applied[:1], joint[:1], targets[:1], self._plant_rows(slice(0, 1)))
        targets[1:] = lead[0][0, :3] + self.offsets
        rest = cfg.transition(self.states[1:], applied[1:], joint[1:], targets[1:], self._plant_rows(slice(1, None)))
        states, rewards_all, flags, energies = (np.concatenate(pair) for pair in zip(lead, rest, strict=True))
        self.states = states
        if self._communicates_acceleration:
            self._leader_acceleration = self._leader_acceleration_under(applied[0])
        if self._paths is not None:
            self._paths.append(states[:, :2])
        # A failure ends the episode for every robot: each earns 0 now and forfeits the steps it will not live.
        outcome = episode_outcome(
            rewards_all[None],
            flags[None, :, 0],
            targets[None],
            np.array([self._steps]),
            self.max_cycles,
            cfg.arena_size,
            self.mode == "track",
        )
        rewards_all = outcome[0][0]
        terminated, truncated, target_out = (bool(flag[0]) for flag in outcome[1:])

        observations = self._observations()
        infos = self._infos(targets, flags, energies)
        for info in infos.values():
            info["target_out_of_arena"] = target_out
        rewards = {name: float(rewards_all[self._robot_index[name]]) for name in self.agents}
        terminations = dict.fromkeys(self.agents, terminated)
        truncations = dict.fromkeys(self.agents, truncated and not terminated)
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _leader_acceleration_under(self, action: NDArray) -> NDArray[np.float64]:
        """The leader's [v̇, ω̇] at its current state under the normalized ``action`` (its own plant)."""
        return _kernels.body_accelerations(self.states[:1], np.asarray(action)[None], self._plant_rows(slice(0, 1)))[0]

    def render(self) -> NDArray[np.uint8] | None:
        return self._draw(min(self.config.arena_size, self._view_reach()), **self._frame())

    def _view_reach(self) -> float:
        """Half the width of the drawn square (m), before the arena's bound: the formation's slots and a margin."""
        return max(4.0, float(np.max(np.abs(self.offsets[:, :2]))) + 2.5)

    def _frame(self) -> dict[str, Any]:
        """What :meth:`render` draws (the keyword arguments of :meth:`pbc_envs.rendering.Renderer.draw`)."""
        return {
            "poses": self.states[:, :3],
            "paths": self._paths.paths() if self._paths is not None else [],
            "targets": self._reward_targets(),
            "reference_path": self.task.reference_path(self.time),
            "time": self.time,
        }

    def state(self) -> NDArray[np.float32]:
        """Global state: all robot states ``[x, y, θ, v, ω]`` stacked (leader first), float32 (n_robots·5,); with
        ``traction``/``actuator`` each robot's full plant state (``config.state_dim`` entries: slip, motors)."""
        return np.clip(self.states, -_FLOAT32_MAX, _FLOAT32_MAX).astype(np.float32).ravel()


def parallel_env(**kwargs: Any) -> FormationParallelEnv:
    """The formation env as a PettingZoo ``ParallelEnv`` (keyword arguments: :class:`FormationParallelEnv`)."""
    return FormationParallelEnv(**kwargs)


def raw_env(**kwargs: Any) -> parallel_to_aec_wrapper:
    """The AEC form without PettingZoo's order-enforcing wrapper."""
    return parallel_to_aec_wrapper(FormationParallelEnv(**kwargs))


def env(**kwargs: Any):
    """The AEC form, through PettingZoo's ``parallel_to_aec`` (order-enforcing wrapper applied)."""
    return parallel_to_aec(FormationParallelEnv(**kwargs))


def _register() -> None:
    """Register ``pbc_envs/Formation-v0`` in PettingZoo's AEC and parallel registries (pettingzoo >= 1.27)."""
    try:
        from pettingzoo.env_registry.registration import aec_registry, parallel_registry, register
    except ImportError:  # pragma: no cover - older PettingZoo has no registry
        return
    env_id = "pbc_envs/Formation-v0"
    if env_id not in parallel_registry:
        register("parallel", env_id, entry_point="pbc_envs.formation_v0:parallel_env")
    if env_id not in aec_registry:
        register("aec", env_id, entry_point="pbc_envs.formation_v0:env")


_register()
