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
"""

from __future__ import annotations

import json
from copy import deepcopy
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from agents.certified.damping import LearnedDampingAgent, damping_parameterization, execute_damping
from agents.residual.agent import ResidualAgent
from agents.residual.features import ObservationNormalizer, augment_observation
from agents.residual.guard import combine
from agents.residual.memory import ActionHistory
from baselines.learned_potential import PotentialShape, ShapedPBC
from pbc_envs.scenarios import scenario_kwargs

__all__ = [
    "FollowerResidualVecEnv",
    "FollowerDampingVecEnv",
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
        gains: Gains preset of the formation PBC (``"paper"`` or ``"tuned"``), the residual's base.
        history: The learner memory (:class:`agents.residual.memory.ActionHistory`), per follower: its last ``history``
            executed actions and velocities and a leaky integral of its formation error (0: none).
        env_kwargs: Keyword arguments of ``formation_v0.parallel_env`` (``mode``, ``params``, ``damping``, …);
            the leader is scripted with its paper PBC.
    """

    def __init__(
        self,
        n_copies: int = 1,
        scale: float = 0.3,
        include_base_action: bool = True,
        seed: int = 0,
        gains: str = "paper",
        history: int = 0,
        **env_kwargs: Any,
    ) -> None:
        import gymnasium as gym

        from pbc_envs import formation_v0
        from pbc_envs.formation_vector import FormationVectorEnv

        if isinstance(n_copies, bool) or int(n_copies) != n_copies or n_copies < 1:
            raise ValueError(f"n_copies must be an integer >= 1, got {n_copies!r}")
        from baselines.pbc_formation import PBCFormation

        self.base_policy = PBCFormation.for_env(formation_v0.parallel_env(**env_kwargs), gains=gains)
        #: All copies, stepped together (copy k: formation k).
        self.formations = FormationVectorEnv(
            int(n_copies), version="v0", **env_kwargs, scripted_leader=self.base_policy.leader
        )
        self.n_copies = int(n_copies)
        self.scale = float(scale)
        self.include_base_action = bool(include_base_action)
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

    def _infos(self, env_infos: dict[str, NDArray]) -> list[dict[str, Any]]:
        """Each follower's info dict (the single env's entries and order) from the vector env's arrays."""
        n = self.num_envs
        columns = []
        for key in self._INFO_KEYS:
            value = env_infos[key]
            if value.ndim == 1:  # one entry per copy
                value = np.repeat(value, self.n_followers)
            columns.append(list(value.reshape(n, -1)) if value.ndim > 2 else value.reshape(n).tolist())
        return [dict(zip(self._INFO_KEYS, values, strict=True)) for values in zip(*columns, strict=True)]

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
