"""Certified learners: RL that chooses the PBC's damping matrix, so every learned policy keeps Theorem 1's
energy balance (``pbc-train --mode damping``).

The learner's action a ∈ [−1, 1]³ is mapped to C(a) ≻ 0 (:class:`baselines.learned_damping.DampingParameterization`)
and executed through the base PBC's Theorem 1 input with that C (:func:`baselines.learned_damping.damping_input`):
dĤ/dt = −ȳᵀC(a)ȳ ≤ 0 for any policy, trained or not, in continuous time under the nominal model.

* :class:`LearnedDampingWrapper`: the env a learner trains on (Gymnasium wrapper; action Box(−1, 1, (3,)), the
  env's observation); ``info["damping_matrix"]`` is the C it executed.
* :class:`LearnedDampingAgent`: a trained SB3 model + its base PBC, with SB3's ``predict`` on raw env observations
  (what ``pbc-eval --policy PATH`` and :func:`agents.residual.load_agent` give for a ``--mode damping`` zip).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.learned_damping import ACTION_DIM, DampingParameterization, damping_input

__all__ = ["LearnedDampingWrapper", "LearnedDampingAgent", "damping_parameterization"]


def damping_parameterization(base_policy: Any) -> DampingParameterization:
    """C(a) around the base law's damping C₀ with the default bounds."""
    return DampingParameterization.around(base_policy.gains.damping_matrix)


def _execute(base_policy: Any, parameterization: DampingParameterization, observation: NDArray, action: ArrayLike):
    """(normalized env action float32 (N, 2), C (N, 2, 2)) for observations (N, k) and learner actions (N, 3)."""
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
        if not callable(getattr(base_policy, "output", None)) or not hasattr(base_policy, "gains"):
            raise ValueError(
                "--mode damping needs a Theorem 1 base law with a passive output; "
                f"{type(base_policy).__name__} has none"
            )
        self.base_policy = base_policy
        self.parameterization = damping_parameterization(base_policy)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self._observation = np.zeros(env.observation_space.shape, np.float32)

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self._observation = observation
        return observation, info

    def step(self, action):
        executed, damping = _execute(
            self.base_policy, self.parameterization, np.asarray(self._observation, np.float64)[None], action
        )
        observation, reward, terminated, truncated, info = self.env.step(executed[0])
        self._observation = observation
        info = {**info, "damping_matrix": damping[0], "executed_action": executed[0]}
        return observation, reward, terminated, truncated, info


class LearnedDampingAgent:
    """A damping learner (SB3 model) and its base PBC: ``predict`` on raw env observations executes
    the base law with C(model(o)).

    Args:
        model: The SB3 model (acts on the env observation, action in [−1, 1]³).
        base_policy: The base Theorem 1 law.
        metadata: What :meth:`save` stores besides the settings (task, algo, env record, …).
    """

    def __init__(self, model: Any, base_policy: Any, metadata: dict[str, Any] | None = None) -> None:
        self.model = model
        self.base_policy = base_policy
        self.parameterization = damping_parameterization(base_policy)
        self.metadata = dict(metadata or {})

    @property
    def env_observation_dim(self) -> int:
        return int(self.base_policy.observation_dim)

    def damping(self, observation: ArrayLike, deterministic: bool = True) -> NDArray[np.float64]:
        """C(o) the agent executes at an observation (2, 2) or a batch (N, 2, 2)."""
        action, _ = self.model.predict(np.asarray(observation, np.float32), deterministic=deterministic)
        return self.parameterization.matrix(action)

    def storage_function(self, observation: ArrayLike):
        """Ĥ at an observation: the base law's storage (C does not enter Ĥ; the learner only changes its rate)."""
        return self.base_policy.storage_function(observation)

    def predict(self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic=True):
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        action, _ = self.model.predict(obs, deterministic=deterministic)
        executed, _ = _execute(self.base_policy, self.parameterization, np.atleast_2d(obs).astype(np.float64), action)
        return (executed[0] if single else executed), state

    def save(self, path: str | Path) -> Path:
        """One SB3 zip with the settings inside (``mode: damping``, the base law, its gains and parameters)."""
        from agents.residual_agent import _gains_dict, _params_dict, write_metadata

        path = Path(path)
        path = path if path.suffix == ".zip" else path.with_suffix(path.suffix + ".zip")
        self.model.save(path)
        write_metadata(
            path,
            {
                **self.metadata,
                "mode": "damping",
                "base_policy": type(self.base_policy).__name__,
                "base_gains": _gains_dict(self.base_policy),
                "nominal_params": _params_dict(self.base_policy.params),
                "action_limits": [float(v) for v in self.base_policy.action_limits],
            },
        )
        return path
