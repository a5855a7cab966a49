"""Certified learners: RL that chooses the PBC's damping matrix, so every learned policy keeps Theorem 1's
energy balance (``pbc-train --mode damping``).

The learner's action a ∈ [−1, 1]³ is mapped to C(a) ≻ 0 (:class:`baselines.learned_damping.DampingParameterization`)
and executed through the base PBC's Theorem 1 input with that C (:func:`baselines.learned_damping.damping_input`):
dĤ/dt = −ȳᵀC(a)ȳ ≤ 0 for any policy, trained or not, in continuous time under the nominal model.

* :class:`LearnedDampingWrapper`: the env a learner trains on (Gymnasium wrapper; action Box(−1, 1, (3,)), the
  env's observation); ``info["damping_matrix"]`` is the C it executed. :class:`VecLearnedDamping`: the same over
  an SB3 ``VecEnv`` (``pbc-train --vector-env``), one batched PBC call per step.
* :class:`LearnedDampingAgent`: a trained SB3 model + its base PBC, with SB3's ``predict`` on raw env observations
  (what ``pbc-eval --policy PATH`` and :func:`agents.registry.load_agent` give for a ``--mode damping`` zip:
  :func:`load_saved`, the loader of the ``damping`` kind).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray
from stable_baselines3.common.vec_env import VecEnvWrapper

from agents.residual.features import ObservationNormalizer
from agents.saved import base_from_metadata, base_record, load_model, write_metadata
from baselines.learned_damping import ACTION_DIM, DampingParameterization, damping_input

__all__ = [
    "LearnedDampingWrapper",
    "VecLearnedDamping",
    "LearnedDampingAgent",
    "damping_parameterization",
    "execute_damping",
    "load_saved",
]


def damping_parameterization(base_policy: Any) -> DampingParameterization:
    """C(a) around the base law's damping C₀ with the default bounds."""
    return DampingParameterization.around(base_policy.gains.damping_matrix)


def execute_damping(
    base_policy: Any, parameterization: DampingParameterization, observation: NDArray, action: ArrayLike
) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
    """What a damping learner's actions execute: (normalized env action float32 (N, 2), C (N, 2, 2)) for
    observations (N, k) and learner actions (N, 3)."""
    damping = parameterization.matrix(np.asarray(action, dtype=np.float64).reshape(-1, ACTION_DIM))
    inputs = damping_input(base_policy, observation, damping)
    return np.clip(inputs / base_policy.action_limits, -1.0, 1.0).astype(np.float32), damping


class LearnedDampingWrapper(gym.Wrapper):
    """The env seen by a damping learner: its action picks C(a), the base PBC's law with that C is executed.

    Args:
        env: A single-robot env (``DiffDriveStabilize-v2`` / ``DiffDriveTrack-v2``, wrappers allowed).
        base_policy: The Theorem 1 law whose damping is learned (:class:`~baselines.PBCStabilizer` or
            :class:`~baselines.PBCTracker`, e.g. ``for_env(env, gains="tuned")``).
    """

    def __init__(self, env: gym.Env, base_policy: Any) -> None:
        super().__init__(env)
        self.base_policy = _check_base(base_policy)
        self.parameterization = damping_parameterization(base_policy)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self._observation = np.zeros(env.observation_space.shape, np.float32)

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self._observation = observation
        return observation, info

    def step(self, action):
        executed, damping = execute_damping(
            self.base_policy, self.parameterization, np.asarray(self._observation, np.float64)[None], action
        )
        observation, reward, terminated, truncated, info = self.env.step(executed[0])
        self._observation = observation
        info = {**info, "damping_matrix": damping[0], "executed_action": executed[0]}
        return observation, reward, terminated, truncated, info


def _check_base(base_policy: Any) -> Any:
    if not callable(getattr(base_policy, "output", None)) or not hasattr(base_policy, "gains"):
        raise ValueError(
            f"--mode damping needs a Theorem 1 base law with a passive output; {type(base_policy).__name__} has none"
        )
    return base_policy


class VecLearnedDamping(VecEnvWrapper):
    """:class:`LearnedDampingWrapper` over an SB3 ``VecEnv`` of single-robot envs: action (N, 3) → C(a) → the base
    law's input for all N rows at once."""

    def __init__(self, venv: Any, base_policy: Any) -> None:
        import gymnasium.spaces

        super().__init__(venv, action_space=gymnasium.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32))
        self.base_policy = _check_base(base_policy)
        self.parameterization = damping_parameterization(base_policy)
        self._observations = np.zeros((venv.num_envs, *venv.observation_space.shape), np.float32)

    def reset(self):
        self._observations = self.venv.reset()
        return self._observations

    def step_async(self, actions) -> None:
        executed, _ = execute_damping(
            self.base_policy, self.parameterization, np.asarray(self._observations, np.float64), actions
        )
        self.venv.step_async(executed)

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        self._observations = observations  # after an episode end: the first observation of the next one
        return observations, rewards, dones, infos


class LearnedDampingAgent:
    """A damping learner (SB3 model) and its base PBC: ``predict`` on raw env observations executes
    the base law with C(model(o)).

    Args:
        model: The SB3 model (acts on the env observation, action in [−1, 1]³).
        base_policy: The base Theorem 1 law.
        metadata: What :meth:`save` stores besides the settings (task, algo, env record, …).
        normalizer: Frozen ``VecNormalize`` statistics of the learner's input (None: raw observations).
    """

    def __init__(
        self, model: Any, base_policy: Any, metadata: dict[str, Any] | None = None, normalizer: Any = None
    ) -> None:
        self.model = model
        self.base_policy = base_policy
        self.parameterization = damping_parameterization(base_policy)
        self.metadata = dict(metadata or {})
        self.normalizer = normalizer

    def _learner_action(self, observation: NDArray, deterministic: bool) -> NDArray:
        learner_input = observation if self.normalizer is None else self.normalizer(observation)
        action, _ = self.model.predict(np.asarray(learner_input, np.float32), deterministic=deterministic)
        return action

    @property
    def env_observation_dim(self) -> int:
        return int(self.base_policy.observation_dim)

    def damping(self, observation: ArrayLike, deterministic: bool = True) -> NDArray[np.float64]:
        """C(o) the agent executes at an observation (2, 2) or a batch (N, 2, 2)."""
        return self.parameterization.matrix(self._learner_action(np.asarray(observation, np.float32), deterministic))

    def storage_function(self, observation: ArrayLike):
        """Ĥ at an observation: the base law's storage (C does not enter Ĥ; the learner only changes its rate)."""
        return self.base_policy.storage_function(observation)

    def predict(self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic=True):
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        action = self._learner_action(obs, deterministic)
        executed, _ = execute_damping(
            self.base_policy, self.parameterization, np.atleast_2d(obs).astype(np.float64), action
        )
        return (executed[0] if single else executed), state

    def save(self, path: str | Path) -> Path:
        """One SB3 zip with the settings inside (``mode: damping``, the base law, its gains and parameters)."""
        path = Path(path)
        path = path if path.suffix == ".zip" else path.with_suffix(path.suffix + ".zip")
        self.model.save(path)
        write_metadata(
            path,
            {
                **self.metadata,
                "mode": "damping",
                "normalizer": None if self.normalizer is None else self.normalizer.as_dict(),
                **base_record(self.base_policy),
            },
        )
        return path


def load_saved(
    path: str | Path, metadata: dict[str, Any], env: gym.Env | None = None, device: str = "cpu"
) -> LearnedDampingAgent:
    """A ``--mode damping`` zip (:meth:`LearnedDampingAgent.save`) whose metadata is ``metadata``, its base law rebuilt
    from the stored gains and nominal parameters (for ``env`` with ``for_env`` if given); the loader of the
    ``damping`` kind (call :func:`agents.registry.load_agent`)."""
    model = load_model(path, metadata, device)
    stored = base_from_metadata(metadata)
    base = stored if env is None else type(stored).for_env(env, stored.gains)
    stats = metadata.get("normalizer")
    return LearnedDampingAgent(model, base, metadata, None if stats is None else ObservationNormalizer(**stats))
