r"""Multi-agent residual RL on the formation env: the followers share one residual policy (parameter sharing).

The leader is scripted (``formation_v0.parallel_env(scripted_leader=<its paper PBC>)``); every follower i
executes

.. math::

    a_i = \operatorname{clip}\bigl(a_\mathrm{PBC}(o_i) + s\,\pi_\theta([o_i, a_\mathrm{PBC}(o_i)]),\,-1,\,1\bigr)

with the *same* parameters θ for all followers and :class:`baselines.pbc_formation.PBCFormation`'s follower law
as the base. :class:`FollowerResidualVecEnv` is a small SB3 ``VecEnv`` adapter (no SuperSuit needed): each
follower of each formation copy is one sub-env, so any SB3 algorithm trains the shared policy on all followers'
transitions. All copies are stepped in one batched call (:class:`pbc_envs.formation_vector.FormationVectorEnv`;
copy k is exactly the single env seeded ``seed + k``). Episodes of all followers of one formation end together;
that copy is then reset (SB3's convention: the step returns its first observation, the last one in
``info["terminal_observation"]``).

:class:`FollowerDampingVecEnv` is the certified learner on the same followers (``experiments/formation_residual.py
--learner damping``): the shared action a ∈ [−1, 1]³ picks each follower's damping matrix C(a) ≻ 0
(:class:`baselines.learned_damping.DampingParameterization` around the follower law's C₀), executed through the
follower law's Theorem 1 input u₀ + (C₀ − C(a))ȳ, so every follower's storage keeps dĤ_i/dt = −ȳᵀC(a)ȳ ≤ 0 (the
position law: minus its kinematic term too) for any policy, trained or not, under the nominal model.

**formation_v1** (bodies, obstacles, layouts; ``experiments/formation_marl.py``): ``FollowerResidualVecEnv(...,
version="v1", avoidance=True, layout=..., follower_observation="leader_state")`` puts the residual on the avoidance
PBC (:class:`baselines.pbc_avoidance.AvoidanceFollower`, ``PBCFormation.for_env(env, avoidance=True)``), which reads
the whole v1 follower observation (sensing block included); ``pure=True`` is IPPO with parameter sharing through
the same code path (the base a :class:`agents.residual.envs.ZeroPolicy`, scale 1, no base action in the input: the
shared policy outputs the whole action). With ``avoidance`` the ``gains`` preset is the scripted leader's only;
the v1 experiments (``experiments/formation_marl.py``, ``experiments/avoidance.py``) pass ``"tuned"``: on the paper
gains the leader wanders metres off its line on ``narrow-passage``. The v1 infos add ``collision`` and
``min_clearance`` per follower, which :class:`FollowerClearanceCost` (training only) turns into a clearance-margin
cost. :func:`formation_episodes`
evaluates any follower policy from seeded starts in one :class:`~pbc_envs.formation_vector.FormationVectorEnv`
(optionally behind the CBF-QP safety filter) and counts the followers' collisions.
"""

from __future__ import annotations

import functools
import json
from copy import deepcopy
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from agents.certified.damping import LearnedDampingAgent, damping_parameterization, execute_damping
from agents.residual.agent import ResidualAgent
from agents.residual.envs import ZeroPolicy
from agents.residual.features import ObservationNormalizer, augment_observation
from agents.residual.guard import combine
from agents.residual.memory import ActionHistory
from baselines.learned_potential import PotentialShape, ShapedPBC
from pbc_envs.scenarios import scenario_kwargs

__all__ = [
    "FollowerResidualVecEnv",
    "FollowerDampingVecEnv",
    "FollowerClearanceCost",
    "formation_episodes",
    "scripted_formation_env",
    "formation_residual_agent",
    "formation_damping_agent",
    "act_formation",
    "env_kwargs",
    "formation_scores",
    "load_follower_run",
]


def env_kwargs(mode: str, scenario: str) -> dict[str, Any]:
    """The formation env arguments (mode ``mode``) of a scenario: the single-robot track/stabilize kwargs, for
    every robot."""
    return {"mode": mode, **scenario_kwargs(mode, scenario)}


def formation_scores(policy: Any, kwargs: dict[str, Any], seeds: list[int], gains: str) -> dict[str, Any]:
    """Per-start followers' formation-error RMSE (m) and failures from each seeded start, every start its own
    copy of the env and all followers of all copies in one batched ``predict`` per step; ``policy`` None runs
    the base PBC, else a residual agent acting for the followers (the leader is its PBC either way)."""
    env, pbc = scripted_formation_env(gains, **kwargs)
    envs = [deepcopy(env) for _ in seeds]
    observations = [e.reset(seed=seed)[0] for e, seed in zip(envs, seeds, strict=True)]
    followers = list(observations[0])
    errors = [[e.formation_errors()] for e in envs]
    alive, failed = np.ones(len(envs), dtype=bool), np.zeros(len(envs), dtype=bool)
    state, episode_start = None, None
    while alive.any():
        batch = np.stack([o[name] for o in observations for name in followers])
        if policy is None:
            actions = pbc.predict(batch, deterministic=True)[0]
        else:
            actions, state = policy.predict(batch, state=state, episode_start=episode_start, deterministic=True)
        for i in np.flatnonzero(alive):
            step = {name: actions[i * len(followers) + k] for k, name in enumerate(followers)}
            new, _, terminations, _, _ = envs[i].step(step)
            errors[i].append(envs[i].formation_errors())
            failed[i] |= any(terminations.values())
            if envs[i].agents:
                observations[i] = new
            else:
                alive[i] = False
    rmse = [float(np.sqrt(np.mean(np.square(e), axis=0)).mean()) for e in errors]
    return {"per_start_rmse": rmse, "rmse": float(np.mean(rmse)), "failures": int(failed.sum())}


def formation_episodes(
    policy: Any,
    kwargs: dict[str, Any],
    seeds: list[int],
    gains: str,
    *,
    version: str = "v0",
    avoidance: bool = False,
    filtered: bool = False,
    follower_law: str = "paper",
    avoidance_gains: Any = None,
    leader_avoidance: bool = False,
) -> dict[str, Any]:
    """One episode from each seeded start, all starts as the formations of one
    :class:`~pbc_envs.formation_vector.FormationVectorEnv` (formation k is the single env reset with ``seeds[k]``)
    and all followers of all formations in one batched ``predict`` per step.

    Args:
        policy: None (the base PBC: the follower law of ``gains``, or the avoidance law with ``avoidance``) or an
            agent with SB3 ``predict`` on raw follower observations (e.g. :func:`formation_residual_agent`'s);
            the leader runs its PBC (``gains``) either way.
        kwargs: The formation env's arguments (``formation_v0``/``formation_v1`` ``parallel_env``).
        seeds: One start per seed.
        gains: Gains preset of the formation PBC.
        version: ``"v0"`` or ``"v1"``. avoidance: The base is the avoidance PBC (v1, ``follower_observation=
            "leader_state"``).
        filtered: Every step's follower actions pass the CBF-QP safety filter
            (:class:`baselines.safety_filter.SafetyFilter`, one QP per formation with its bodies and obstacles,
            the leader's action fixed): v1 only.
        follower_law: The base's follower law (``PBCFormation.for_env``'s ``follower_law``, e.g.
            ``"leader-tracking"``, which needs ``follower_observation="leader_state"``). On v1 without
            ``avoidance`` the base is a formation_v0 law: it reads the observations without their sensing block
            (``formation_v1``'s ``v0_observations``); a ``policy`` always reads the raw ones.
        avoidance_gains: The avoidance PBC's :class:`baselines.pbc_avoidance.AvoidanceGains` (default: its
            defaults); only with ``avoidance``.
        leader_avoidance: The leader runs the avoidance law too (``PBCFormation.for_env``'s ``leader_avoidance``,
            :class:`baselines.pbc_avoidance.AvoidanceLeader`), each formation's leader avoiding that formation's
            obstacles (the vector env's ``obstacles``, bound to the leader law); only with ``avoidance``.

    Returns:
        ``per_start_rmse`` (mean over followers of the formation-error RMSE |p_i − p_L − r_i| over the episode, m),
        ``rmse`` (their mean), ``mean_formation_error`` and ``final_formation_error`` (per start: the followers'
        mean |p_i − p_L − r_i| averaged over the episode's steps, the start excluded, and after its last step, m),
        ``failures`` (episodes ended by a failure), ``failed`` (per start), ``steps`` (each episode's length in
        control steps); v1 also per start
        ``collision_steps`` (steps in which some follower's body overlaps another robot or an obstacle),
        ``collided`` (such a step happened), ``min_clearance`` (the followers' smallest clearance over the
        episode, start included, m), ``start_clearance`` (the smallest clearance of any robot, the leader
        included, at the start, m) and ``leader_obstacle_steps`` (the leader, which avoids nothing, overlapping
        an obstacle), and ``collision_share`` (share of the starts with a follower collision),
        ``collision_steps_mean``, ``filter_interventions`` (steps × formations where the filter changed an
        action; 0 unfiltered); ``leader_error`` (per start: the leader's distance |p_L − p_d| to its reference
        point, the origin in stabilize mode, averaged over the episode's steps, the start excluded, m).
    """
    from baselines.pbc_formation import PBCFormation
    from pbc_envs import formation_v0, formation_v1
    from pbc_envs.formation_vector import FormationVectorEnv

    module = formation_v1 if version == "v1" else formation_v0
    v1 = version == "v1"
    if filtered and not v1:
        raise ValueError("filtered=True needs version='v1' (bodies and obstacles)")
    if avoidance_gains is not None and not avoidance:
        raise ValueError("avoidance_gains needs avoidance=True (they are the avoidance PBC's gains)")
    single = module.parallel_env(**kwargs)
    pbc = PBCFormation.for_env(
        single,
        gains=gains,
        follower_law=follower_law,
        avoidance=avoidance,
        avoidance_gains=avoidance_gains,
        leader_avoidance=leader_avoidance,
    )
    envs = FormationVectorEnv(len(seeds), version=version, **kwargs, scripted_leader=pbc.leader)
    if leader_avoidance:
        # each formation's leader avoids its own formation's obstacles (read at every step: resets redraw them)
        pbc.leader.obstacles = functools.partial(getattr, envs, "obstacles")
    acting = pbc if policy is None else policy
    # A formation_v0 follower law on v1 reads the observations without their sensing block.
    follower = envs.followers[0]
    strip = v1 and policy is None and not avoidance
    observations, infos = envs.reset(seed=list(seeds))
    batch, n = len(seeds), envs.n_followers
    errors = [infos["formation_error"]]  # (B, n) per step; start k's episode is the first lengths[k] rows
    lengths = np.ones(batch, dtype=int)
    alive, failed = np.ones(batch, dtype=bool), np.zeros(batch, dtype=bool)
    collision_steps = np.zeros(batch, dtype=int)
    leader_steps = np.zeros(batch, dtype=int)
    leader_error = np.zeros(batch)
    clearance = np.full(batch, np.inf)
    start_clearance = np.full(batch, np.inf)
    if v1:
        clearance = infos["min_clearance"].min(axis=-1)
        collision_steps += infos["collision"].any(axis=-1)
        start_clearance = formation_v1.smallest_clearances(envs.states[..., :2], envs.robot_radii, envs.obstacles)[0]
        start_clearance = start_clearance.min(axis=-1)
    safety = _formation_filters(envs) if filtered else None
    interventions, state = 0, None
    while alive.any():
        flat = observations.reshape(batch * n, -1)
        if strip:
            flat = single.v0_observations({follower: flat})[follower]
        actions, state = acting.predict(flat, state=state, deterministic=True)
        actions = np.asarray(actions, dtype=np.float32).reshape(batch, n, -1)
        if safety is not None:
            leader = envs.scripted_leader_actions()
            for row in np.flatnonzero(alive).tolist():
                proposed = np.concatenate([leader[row : row + 1], actions[row]]).astype(np.float64)
                controlled = np.arange(n + 1) > 0
                safe = safety[row].filter(envs.states[row, :, :5], proposed, controlled)
                interventions += int(safety[row].last_active and not np.allclose(safe, np.clip(proposed, -1, 1)))
                actions[row] = safe[1:]
        observations, _, terminated, truncated, infos = envs.step(actions)
        errors.append(infos["formation_error"])
        lengths += alive
        leader_target = envs.leader_targets()[:, :2]
        leader_error += np.where(alive, np.hypot(*(envs.states[:, 0, :2] - leader_target).T), 0.0)
        failed |= alive & terminated
        if v1:
            collision_steps += alive & infos["collision"].any(axis=-1)
            clearance = np.where(alive, np.minimum(clearance, infos["min_clearance"].min(axis=-1)), clearance)
            _, _, _, obstacle = formation_v1.clearances(envs.states[:, :1, :2], envs.robot_radii[:1], envs.obstacles)
            leader_steps += alive & (obstacle[:, 0].min(axis=-1, initial=np.inf) < 0.0)
        alive &= ~(terminated | truncated)
    stacked = np.stack(errors)
    rmse = [float(np.sqrt(np.mean(np.square(stacked[: lengths[k], k]), axis=0)).mean()) for k in range(batch)]
    result: dict[str, Any] = {
        "per_start_rmse": rmse,
        "rmse": float(np.mean(rmse)),
        "mean_formation_error": [float(stacked[1 : lengths[k], k].mean(axis=-1).mean()) for k in range(batch)],
        "final_formation_error": [float(stacked[lengths[k] - 1, k].mean()) for k in range(batch)],
        "failures": int(failed.sum()),
        "failed": failed.tolist(),
        "steps": (lengths - 1).tolist(),
        "leader_error": (leader_error / np.maximum(lengths - 1, 1)).tolist(),
    }
    if v1:
        result.update(
            collision_steps=collision_steps.tolist(),
            collided=(collision_steps > 0).tolist(),
            min_clearance=clearance.tolist(),
            start_clearance=start_clearance.tolist(),
            leader_obstacle_steps=leader_steps.tolist(),
            collision_share=float(np.mean(collision_steps > 0)),
            collision_steps_mean=float(np.mean(collision_steps)),
            filter_interventions=interventions,
        )
    return result


def _formation_filters(envs: Any) -> list[Any]:
    """One :class:`baselines.safety_filter.SafetyFilter` per formation of a v1 vector env (its bodies and its
    obstacles, the controllers' nominal model and action limits)."""
    from baselines.safety_filter import SafetyFilter

    return [
        SafetyFilter(envs.robot_radii, obstacles, envs.nominal_params, envs.action_limits)
        for obstacles in envs.obstacles
    ]


def scripted_formation_env(gains: str = "paper", **env_kwargs: Any):
    """A formation env (``formation_v0.parallel_env(**env_kwargs)``) whose leader is driven by its PBC, and that
    formation PBC (gains preset ``gains``), built for the env's nominal model: ``(env, pbc)``, followers as agents.

    The leader's law is passed in as ``scripted_leader`` (``pbc_envs`` does not import the controllers).
    """
    from baselines.pbc_formation import PBCFormation
    from pbc_envs import formation_v0

    pbc = PBCFormation.for_env(formation_v0.parallel_env(**env_kwargs), gains=gains)
    return formation_v0.parallel_env(**env_kwargs, scripted_leader=pbc.leader), pbc


class FollowerResidualVecEnv(VecEnv):
    """SB3 ``VecEnv`` over ``n_copies`` formation envs × their followers, actions = shared residuals.

    Args:
        n_copies: Number of independent formation envs.
        scale: Residual share s of the normalized action range.
        include_base_action: Append the follower PBC action to each follower's observation.
        seed: Seed of the first copy (copy k uses ``seed + k``).
        gains: Gains preset of the formation PBC (``"paper"`` or ``"tuned"``), the residual's base (with
            ``avoidance``: the leader's preset; the followers run the avoidance law's default gains).
        history: The learner memory (:class:`agents.residual.memory.ActionHistory`), per follower: its last ``history``
            executed actions and velocities and a leaky integral of its formation error (0: none).
        version: ``"v0"`` (:mod:`pbc_envs.formation_v0`, default) or ``"v1"`` (:mod:`pbc_envs.formation_v1`: bodies,
            obstacles, ``layout``); on v1 the base is the avoidance PBC (``avoidance=True``) or none (``pure``).
        avoidance: The followers' base is :class:`baselines.pbc_avoidance.AvoidanceFollower`
            (``PBCFormation.for_env(env, avoidance=True)``: v1 with ``follower_observation="leader_state"``).
        pure: IPPO with parameter sharing: the base is a :class:`~agents.residual.envs.ZeroPolicy`, ``scale`` is 1
            and ``include_base_action`` False whatever is passed (the learner outputs the whole action); the
            leader is still scripted with its PBC.
        env_kwargs: Keyword arguments of ``formation_v0.parallel_env`` / ``formation_v1.parallel_env`` (``mode``,
            ``params``, ``damping``, ``layout``, …); the leader is scripted with its PBC.
    """

    def __init__(
        self,
        n_copies: int = 1,
        scale: float = 0.3,
        include_base_action: bool = True,
        seed: int = 0,
        gains: str = "paper",
        history: int = 0,
        *,
        version: str = "v0",
        avoidance: bool = False,
        pure: bool = False,
        **env_kwargs: Any,
    ) -> None:
        import gymnasium as gym

        from pbc_envs import formation_v0, formation_v1
        from pbc_envs.formation_vector import VERSIONS, FormationVectorEnv

        if isinstance(n_copies, bool) or int(n_copies) != n_copies or n_copies < 1:
            raise ValueError(f"n_copies must be an integer >= 1, got {n_copies!r}")
        if version not in VERSIONS:
            raise ValueError(f"version must be one of {VERSIONS}, got {version!r}")
        if version == "v1" and not (avoidance or pure):
            raise ValueError(
                "version='v1' needs avoidance=True (the residual on the avoidance PBC, which reads the sensing block) "
                "or pure=True (no base); the v0 follower laws do not read v1 observations"
            )
        from baselines.pbc_formation import PBCFormation

        module = formation_v1 if version == "v1" else formation_v0
        #: The formation PBC: the scripted leader's law and (unless ``pure``) the followers' base.
        self.formation_policy = PBCFormation.for_env(
            module.parallel_env(**env_kwargs), gains=gains, avoidance=bool(avoidance)
        )
        self.pure = bool(pure)
        self.avoidance = bool(avoidance)
        self.version = version
        #: The followers' base: the formation PBC (its ``predict`` is the follower law), or 0 in pure mode.
        self.base_policy: Any = ZeroPolicy() if self.pure else self.formation_policy
        #: All copies, stepped together (copy k: formation k).
        self.formations = FormationVectorEnv(
            int(n_copies), version=version, **env_kwargs, scripted_leader=self.formation_policy.leader
        )
        self.n_copies = int(n_copies)
        self.scale = 1.0 if self.pure else float(scale)
        self.include_base_action = False if self.pure else bool(include_base_action)
        self.followers = list(self.formations.possible_agents)
        self.n_followers = len(self.followers)
        space = self.formations.single_observation_space
        low, high = space.low, space.high
        if self.include_base_action:
            low, high = np.concatenate([low, -np.ones(2, np.float32)]), np.concatenate([high, np.ones(2, np.float32)])
        self.history = int(history)
        if self.history:
            extra = np.full(4 * self.history + 3, np.inf, np.float32)
            low, high = np.concatenate([low, -extra]), np.concatenate([high, extra])
        observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.render_mode = None
        super().__init__(n_copies * self.n_followers, observation_space, action_space)
        self._seed = int(seed)
        self._seeded = False
        self._raw = np.zeros((self.num_envs, space.shape[0]), np.float32)
        self._base = np.zeros((self.num_envs, 2), np.float32)
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.num_envs, dtype=int)
        self._actions: NDArray[np.float32] | None = None
        self._memory = ActionHistory(self.history, self.num_envs) if self.history else None
        self._info_keys = self._INFO_KEYS + (self._V1_INFO_KEYS if version == "v1" else ())

    #: Whether the learner's executed action or input needs the follower law's action (computed once per step).
    uses_base_action = True

    @property
    def copies(self) -> list[Any]:
        """A single formation env with the copies' arguments (one entry: its spaces, reference and controller
        attributes; the copies themselves are the formations of :attr:`formations`)."""
        return [self.formations.single_env]

    def _store(self, observations: NDArray[np.float32], copies: NDArray[np.bool_] | None = None) -> None:
        """Store the followers' observations (n_copies, n_followers, obs_dim) of all copies (or of ``copies``)
        and the follower law's actions on them (one batched call)."""
        if copies is None:
            raw = observations.reshape(self.num_envs, -1)
            self._raw[:] = raw
            if self.uses_base_action:
                self._base[:] = self.base_policy.predict(raw)[0]
            return
        rows = np.repeat(copies, self.n_followers)
        raw = observations[copies].reshape(-1, observations.shape[-1])
        self._raw[rows] = raw
        if self.uses_base_action:
            self._base[rows] = self.base_policy.predict(raw)[0]

    def _augmented(self, rows: slice | None = None) -> NDArray[np.float32]:
        rows = slice(None) if rows is None else rows
        history = None if self._memory is None else self._memory.features()[rows]
        return augment_observation(self._raw[rows], self._base[rows], self.include_base_action, history=history)

    def reset(self) -> NDArray[np.float32]:
        """Reset every copy; the first call seeds copy k with ``seed + k``, later ones continue its RNG."""
        observations, _ = self.formations.reset(seed=None if self._seeded else self._seed)
        self._store(observations)
        if self._memory is not None:
            self._memory.reset(self._raw, np.ones(self.num_envs, dtype=bool))
        self._seeded = True
        self._returns[:] = 0.0
        self._lengths[:] = 0
        return self._augmented()

    def step_async(self, actions: NDArray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, *self.action_space.shape)

    def executed_actions(self) -> NDArray[np.float32]:
        """The followers' normalized env actions (num_envs, 2) for the learner's actions of this step."""
        return combine(self._base, self._actions, self.scale)

    def step_wait(self):
        executed = self.executed_actions()
        if self._memory is not None:
            self._memory.push(executed, self._raw)
        shape = (self.n_copies, self.n_followers)
        observations, rewards, terminated, truncated, env_infos = self.formations.step(executed.reshape(*shape, -1))
        rewards = rewards.astype(np.float32).reshape(self.num_envs)
        self._returns += rewards
        self._lengths += 1
        done_copies = terminated | truncated
        self._store(observations)
        infos = self._infos(env_infos)
        dones = np.repeat(done_copies, self.n_followers)
        if done_copies.any():
            time_limit = np.repeat(truncated & ~terminated, self.n_followers)
            for row in np.flatnonzero(dones).tolist():
                infos[row]["TimeLimit.truncated"] = bool(time_limit[row])
                infos[row]["terminal_observation"] = self._augmented(slice(row, row + 1))[0]
                infos[row]["episode"] = {"r": float(self._returns[row]), "l": int(self._lengths[row])}
            self._returns[dones] = 0.0
            self._lengths[dones] = 0
            # SB3's convention: the done copies start over now (the vector env's next-step autoreset is not used).
            observations, _ = self.formations.reset(options={"reset_mask": done_copies})
            self._store(observations, done_copies)
            if self._memory is not None:
                self._memory.reset(self._raw, dones)
        return self._augmented(), rewards, dones, infos

    #: The single env's follower info entries, in its order (per follower, per copy, or per follower again).
    _INFO_KEYS = ("state", "time", "energy", "target", "pose_error", "heading_error", "diverged", "out_of_arena")
    _INFO_KEYS += ("speed_limit", "formation_error", "target_out_of_arena")
    #: formation_v1's extra entries (per follower, and per copy).
    _V1_INFO_KEYS = ("collision", "min_clearance", "collision_terminated")

    def _infos(self, env_infos: dict[str, NDArray]) -> list[dict[str, Any]]:
        """Each follower's info dict (the single env's entries and order) from the vector env's arrays."""
        n = self.num_envs
        columns = []
        for key in self._info_keys:
            value = env_infos[key]
            if value.ndim == 1:  # one entry per copy
                value = np.repeat(value, self.n_followers)
            columns.append(list(value.reshape(n, -1)) if value.ndim > 2 else value.reshape(n).tolist())
        return [dict(zip(self._info_keys, values, strict=True)) for values in zip(*columns, strict=True)]

    def close(self) -> None:
        self.formations.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


class FollowerDampingVecEnv(FollowerResidualVecEnv):
    """SB3 ``VecEnv`` over ``n_copies`` formation envs × their followers whose shared action picks each follower's
    damping matrix: action a (3,) → C(a) ≻ 0 → the follower law's input u₀ + (C₀ − C(a))ȳ (module docstring).

    The learner's input is the follower observation alone (no base action, no memory: the certified agent
    :class:`agents.certified.damping.LearnedDampingAgent` acts on raw observations).

    Args:
        n_copies, seed, gains, env_kwargs: As :class:`FollowerResidualVecEnv` (``gains``: the preset of the
            follower law whose damping is learned; ``follower_law`` is not an env argument: the formation PBC's
            default, the paper's law).
    """

    def __init__(self, n_copies: int = 1, seed: int = 0, gains: str = "paper", **env_kwargs: Any) -> None:
        import gymnasium as gym

        from baselines.learned_damping import ACTION_DIM

        super().__init__(n_copies, 1.0, False, seed, gains, 0, **env_kwargs)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self.parameterization = damping_parameterization(self.base_policy.follower)

    #: The damping learner executes the law itself (u₀ + (C₀ − C)ȳ) and does not see u₀.
    uses_base_action = False

    def executed_actions(self) -> NDArray[np.float32]:
        return execute_damping(
            self.base_policy.follower, self.parameterization, self._raw.astype(np.float64), self._actions
        )[0]


class FollowerClearanceCost(VecEnvWrapper):
    """Training only: a clearance-margin cost on a v1 :class:`FollowerResidualVecEnv` (every row a follower).

    Row i's reward becomes ``r_i − weight · clip(1 − c_i / margin, 0, 1)``, with ``c_i`` the follower's
    ``info["min_clearance"]`` (m, its smallest clearance to any other robot or obstacle after the step): 0 while
    the follower keeps ``margin`` m of clearance, growing linearly to ``weight`` at contact and staying there while
    it overlaps. The env's own per-step collision cost (formation_v1's ``collision_cost`` on ``info["collision"]``)
    is already in ``r_i``; selection and tests do not use rewards.
    """

    def __init__(self, venv: Any, margin: float, weight: float) -> None:
        if not margin > 0.0 or not weight >= 0.0:
            raise ValueError(f"margin must be > 0 (m) and weight >= 0, got margin={margin!r}, weight={weight!r}")
        super().__init__(venv)
        self.margin, self.weight = float(margin), float(weight)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        clearance = np.array([info["min_clearance"] for info in infos], dtype=np.float64)
        cost = self.weight * np.clip(1.0 - clearance / self.margin, 0.0, 1.0)
        return observations, (np.asarray(rewards, dtype=np.float64) - cost).astype(np.float32), dones, infos


def formation_residual_agent(
    model: Any, vec_env: FollowerResidualVecEnv, normalizer: ObservationNormalizer | None = None, **metadata: Any
) -> ResidualAgent:
    """The shared follower policy as a :class:`ResidualAgent` on raw follower observations (batched);
    ``normalizer``: the frozen input statistics it was trained with (SB3 ``VecNormalize``)."""
    return ResidualAgent(
        model,
        vec_env.base_policy,
        vec_env.scale,
        vec_env.include_base_action,
        {"formation": True, **metadata},
        normalizer=normalizer,
        history=vec_env.history,
    )


def formation_damping_agent(
    model: Any, vec_env: FollowerDampingVecEnv, normalizer: ObservationNormalizer | None = None, **metadata: Any
):
    """The shared damping policy as a :class:`agents.certified.damping.LearnedDampingAgent` of the follower law, on raw
    follower observations (batched); ``normalizer``: the frozen input statistics it was trained with."""
    return LearnedDampingAgent(model, vec_env.base_policy.follower, {"formation": True, **metadata}, normalizer)


def act_formation(
    agent: ResidualAgent, observations: dict[str, NDArray], state: Any = None
) -> tuple[dict[str, NDArray[np.float32]], Any]:
    """Actions of all followers (one batched, deterministic call of the shared policy) and the agent's state
    (its memory, to pass back at the next step; None starts afresh)."""
    names = list(observations)
    batch, state = agent.predict(np.stack([observations[name] for name in names]), state=state, deterministic=True)
    return dict(zip(names, batch, strict=True)), state


def load_follower_run(
    run: str | Path,
    learner: str,
    mode: str = "track",
    gains: str = "tuned",
    scale: float = 0.3,
    history: int = 1,
    scenario: str = "randomized",
) -> Any:
    """The selected agent of a finished run folder of ``experiments/formation_residual.py``: ``learner``
    ``residual`` or ``damping`` from its ``model.zip`` and ``normalizer.npz`` (the shared policy on a one-copy
    follower env of ``scenario``, ``gains``, ``scale`` and ``history`` as trained), ``shaping`` from its
    ``shape.json`` (the follower law of ``gains`` with the learned potential w_φ added)."""
    run = Path(run)
    if learner == "shaping":
        shape = json.loads((run / "shape.json").read_text())
        law = scripted_formation_env(gains, **env_kwargs(mode, "nominal"))[1].follower
        return ShapedPBC(law, PotentialShape.from_vector(np.asarray(shape["theta"]), hidden=shape["hidden"]))
    if learner not in ("residual", "damping"):
        raise ValueError(f"learner must be residual, damping or shaping, got {learner!r}")
    model = PPO.load(run / "model.zip", device="cpu")
    stats = np.load(run / "normalizer.npz")
    normalizer = ObservationNormalizer(stats["mean"], stats["var"])
    if learner == "damping":
        vec = FollowerDampingVecEnv(1, gains=gains, **env_kwargs(mode, scenario))
        return formation_damping_agent(model, vec, normalizer, mode=mode)
    vec = FollowerResidualVecEnv(1, scale, gains=gains, history=history, **env_kwargs(mode, scenario))
    return formation_residual_agent(model, vec, normalizer, mode=mode)
