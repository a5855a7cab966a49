"""Training-only rewards of ``pbc-train``: the reward scale and offset of the vector path (:class:`VecRewardScale`)
and the penalty on the residual the learner chose (:class:`ResidualPenalty`, :class:`VecResidualPenalty`).
Evaluations always use the env's own reward.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

__all__ = ["ResidualPenalty", "VecRewardScale", "VecResidualPenalty"]


class ResidualPenalty(gym.Wrapper):
    """Training-only: reward − weight · |a_RL|² (the residual action the learner chose, in [−1, 1]²)."""

    def __init__(self, env: gym.Env, weight: float) -> None:
        super().__init__(env)
        self.weight = float(weight)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        residual = np.asarray(info["residual_action"], dtype=np.float64)
        return observation, reward - self.weight * float(residual @ residual), terminated, truncated, info


class VecRewardScale(VecEnvWrapper):
    """Training-only: ``reward_scale`` × (the env's reward + ``reward_offset``), for every row of an SB3
    ``VecEnv``."""

    def __init__(self, venv: Any, reward_scale: float, reward_offset: float = 0.0):
        super().__init__(venv)
        self.reward_scale = float(reward_scale)
        self.reward_offset = float(reward_offset)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        shifted = np.asarray(rewards, dtype=np.float64) + self.reward_offset
        scaled = (self.reward_scale * shifted).astype(np.float32)
        return observations, scaled, dones, infos


class VecResidualPenalty(VecEnvWrapper):
    """Training-only, every row: reward − weight · |a_RL|² of the residual the learner chose (in [−1, 1]²), as
    :class:`ResidualPenalty` for one env."""

    def __init__(self, venv: Any, weight: float):
        super().__init__(venv)
        self.weight = float(weight)
        self._penalty = np.zeros(venv.num_envs)

    def reset(self):
        return self.venv.reset()

    def step_async(self, actions):
        residual = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        self._penalty = self.weight * np.sum(residual * residual, axis=1)
        self.venv.step_async(actions)

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        return observations, (np.asarray(rewards) - self._penalty).astype(np.float32), dones, infos
