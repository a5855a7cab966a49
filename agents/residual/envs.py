"""The envs a residual learner trains on: :class:`ResidualWrapper` (a Gymnasium wrapper) and :class:`ResidualVecEnv`
(the same semantics as an SB3 ``VecEnvWrapper`` over a batched env, one batched PBC call per step), whose action is
the residual added to the base controller's (:func:`base_controller_for`, or :class:`ZeroPolicy` for pure RL
through the same code path) and whose observation is the learner's input (:mod:`agents.residual.features`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray
from stable_baselines3.common.vec_env import VecEnvWrapper

from agents.residual.features import (
    augment_observation,
    check_features,
    check_sensed_space,
    learner_space,
    paper_observation,
)
from agents.residual.gate import check_slip_gate, gate_of
from agents.residual.guard import base_terms, check_guard, check_scale, combine
from agents.residual.memory import ActionHistory, check_history

__all__ = ["base_controller_for", "ZeroPolicy", "ResidualWrapper", "ResidualVecEnv"]


def base_controller_for(env: gym.Env, gains: str = "paper"):
    """The PBC for an env with the gains preset ``gains`` (``"paper"`` or ``"tuned"``):
    :class:`~baselines.PBCStabilizer` or :class:`~baselines.PBCTracker` (single robot, or a vector env of one),
    :class:`~baselines.pbc_formation.PBCFormation` (formation env; its ``predict`` is the follower law)."""
    from baselines import pbc_for_env

    return pbc_for_env(env, gains)


class ZeroPolicy:
    """A base policy whose action is always 0 (pure RL through the residual code path: scale 1, no base input)."""

    def predict(self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic=True):
        observation = np.asarray(observation)
        return np.zeros(observation.shape[:-1] + (2,), dtype=np.float32), state


class ResidualWrapper(gym.Wrapper):
    """The env seen by a residual learner: its action is the correction added to the base controller's.

    Args:
        env: A single-robot env (``DiffDriveStabilize-v2`` / ``DiffDriveTrack-v2``, wrappers allowed).
        base_policy: Object with SB3 ``predict`` on the env's observation (default: the paper PBC for ``env``).
        scale: s > 0, the residual's share of the normalized action range.
        include_base_action: Append the base action to the observation.
        features: Extra learner features (:data:`FEATURES`; ``"tracking_error"``: track task only;
            ``"sensors"``: an env wrapped in :class:`pbc_envs.wrappers.SensedObservation`, whose readings the
            learner sees and the base does not).
        passivity_guard: Execute the guarded residual (:func:`guard_residual`): the residual never injects energy
            into the base PBC's storage (the base needs ``passive_output``).
        history: Append the learner memory (:class:`ActionHistory`: the last ``history`` executed actions and
            velocities and the leaky error integral; 0: none).
        slip_gate: The slip gate's width w (m/s; 0: no gate): the residual is multiplied by γ(ς) of the wheels'
            slip, so it acts only while they slip (:mod:`agents.residual.gate`; needs ``features="sensors"``).

    ``info`` of every step gains ``base_action``, ``residual_action`` and ``executed_action``.
    """

    def __init__(
        self,
        env: gym.Env,
        base_policy: Any = None,
        scale: float = 0.2,
        include_base_action: bool = True,
        features: str = "none",
        passivity_guard: bool = False,
        history: int = 0,
        slip_gate: float = 0.0,
    ) -> None:
        super().__init__(env)
        self.base_policy = base_policy if base_policy is not None else base_controller_for(env)
        self.scale = check_scale(scale)
        self.include_base_action = bool(include_base_action)
        self.features = check_features(features)
        check_sensed_space(env.observation_space, self.features)
        self.passivity_guard = check_guard(passivity_guard, self.base_policy)
        self.history = check_history(history)
        self.slip_gate = check_slip_gate(slip_gate, self.features, self.base_policy)
        self._gate = None
        self.action_space = gym.spaces.Box(-1.0, 1.0, env.action_space.shape, np.float32)
        self.observation_space = learner_space(
            env.observation_space, self.include_base_action, self.features, self.history
        )
        self._base_action = np.zeros(2, np.float32)
        self._output = None
        self._memory = ActionHistory(self.history, 1) if self.history else None
        self._observation = None

    def _augment(self, observation: NDArray) -> NDArray[np.float32]:
        self._observation = paper_observation(observation, self.features)
        self._base_action, self._output = base_terms(self.base_policy, self._observation, self.passivity_guard)
        self._gate = gate_of(self.base_policy, observation, self.slip_gate)
        history = None if self._memory is None else self._memory.features()[0]
        return augment_observation(observation, self._base_action, self.include_base_action, self.features, history)

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        if self._memory is not None:
            self._memory.reset(paper_observation(observation, self.features)[None])
        return self._augment(observation), info

    def step(self, action):
        residual = np.asarray(action, dtype=np.float32)
        base_action = self._base_action
        limits = getattr(self.base_policy, "action_limits", None)
        executed = combine(base_action, residual, self.scale, self.passivity_guard, self._output, limits, self._gate)
        if self._memory is not None:
            self._memory.push(executed[None], np.asarray(self._observation)[None])
        observation, reward, terminated, truncated, info = self.env.step(executed)
        info = {**info, "base_action": base_action, "residual_action": residual, "executed_action": executed}
        return self._augment(observation), reward, terminated, truncated, info


class ResidualVecEnv(VecEnvWrapper):
    """:class:`ResidualWrapper` for a batch: an SB3 ``VecEnvWrapper`` whose actions are the N residuals.

    Step: ``executed = combine(a_PBC(o), a_RL, scale)`` for all N rows at once (one batched ``predict``), with
    ``o`` the raw observations of the wrapped ``VecEnv`` (the PBC never sees a normalized input: put
    ``VecNormalize`` *outside* this wrapper). The returned observations are :func:`augment_observation` of the
    new raw ones; ``infos[i]["terminal_observation"]`` is augmented the same way (with the base action of that
    terminal observation), so value bootstrapping on truncation sees what the policy would.

    Args:
        venv: An SB3 ``VecEnv`` of a single-robot task (e.g. :class:`pbc_envs.sb3.SB3VecEnvAdapter`).
        base_policy: Batched SB3 ``predict`` on the raw observations (default: the paper PBC of the task, built
            with ``for_env`` from the adapter's native env).
        scale: s > 0. include_base_action: append a_PBC. features: see :data:`FEATURES`.
        passivity_guard: Execute the guarded residual (:func:`guard_residual`), as :class:`ResidualWrapper`.
        history: Append the last ``history`` executed actions and velocities (:class:`ActionHistory`), per row;
            a finished episode's terminal observation sees its own history, the next one starts afresh.
        slip_gate: The slip gate's width (m/s; 0: none), as :class:`ResidualWrapper`.

    ``infos[i]`` gains ``executed_action`` (the action the plant received, before any delay).
    """

    def __init__(
        self,
        venv: Any,
        base_policy: Any = None,
        scale: float = 0.2,
        include_base_action: bool = True,
        features: str = "none",
        passivity_guard: bool = False,
        history: int = 0,
        slip_gate: float = 0.0,
    ) -> None:
        if base_policy is None:
            inner = venv
            while not hasattr(inner, "env") and hasattr(inner, "venv"):
                inner = inner.venv
            base_policy = base_controller_for(inner.env)
        self.base_policy = base_policy
        self.scale = check_scale(scale)
        self.include_base_action = bool(include_base_action)
        self.features = check_features(features)
        check_sensed_space(venv.observation_space, self.features)
        self.passivity_guard = check_guard(passivity_guard, base_policy)
        self.history = check_history(history)
        self.slip_gate = check_slip_gate(slip_gate, self.features, base_policy)
        self._gates = None
        space = learner_space(venv.observation_space, self.include_base_action, self.features, self.history)
        super().__init__(venv, observation_space=space, action_space=gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
        self._base_actions = np.zeros((self.num_envs, 2), np.float32)
        self._outputs = None
        self._memory = ActionHistory(self.history, self.num_envs) if self.history else None
        self._observations = None

    def _base(self, observations: NDArray) -> NDArray[np.float32]:
        return base_terms(self.base_policy, paper_observation(observations, self.features))[0]

    def _history(self) -> NDArray[np.float32] | None:
        return None if self._memory is None else self._memory.features()

    def _augment(self, observations: NDArray) -> NDArray[np.float32]:
        self._observations = paper_observation(observations, self.features)
        self._base_actions, self._outputs = base_terms(self.base_policy, self._observations, self.passivity_guard)
        self._gates = gate_of(self.base_policy, observations, self.slip_gate)
        return augment_observation(
            observations, self._base_actions, self.include_base_action, self.features, self._history()
        )

    def reset(self):
        observations = self.venv.reset()
        if self._memory is not None:
            self._memory.reset(paper_observation(observations, self.features))
        return self._augment(observations)

    def step_async(self, actions: NDArray) -> None:
        residual = np.asarray(actions, dtype=np.float32)
        limits = getattr(self.base_policy, "action_limits", None)
        executed = combine(
            self._base_actions, residual, self.scale, self.passivity_guard, self._outputs, limits, self._gates
        )
        self._executed = executed
        if self._memory is not None:
            self._memory.push(executed, self._observations)
        self.venv.step_async(executed)

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        history = self._history()
        for index, info in enumerate(infos):
            info["executed_action"] = self._executed[index]
            if "terminal_observation" in info:
                terminal = np.asarray(info["terminal_observation"])[None]
                base = self._base(terminal)
                own = None if history is None else history[index : index + 1]
                augmented = augment_observation(terminal, base, self.include_base_action, self.features, own)
                info["terminal_observation"] = augmented[0]
        if self._memory is not None and np.any(dones):
            self._memory.reset(paper_observation(observations, self.features), np.asarray(dones, dtype=bool))
        return self._augment(observations), rewards, dones, infos
