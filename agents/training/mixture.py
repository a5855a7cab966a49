"""Training on a mixture of scenarios: one SB3 ``VecEnv`` whose rows come from several native vector envs.

``pbc-train --nominal-share p`` trains on ``round(p · n_envs)`` robots of the nominal plant beside the training
scenario's robots, in every rollout: a residual that learns a correction for the average randomized plant is
then charged for what that correction costs the plant the PBC was designed for (do no harm), and the learner
memory (``--history``) has both to tell apart. Both parts are :class:`pbc_envs.sb3.SB3VecEnvAdapter` over
native vector envs of the same task, so every row follows SB3's conventions (autoreset, terminal observations).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

__all__ = ["ConcatVecEnv"]


class ConcatVecEnv(VecEnv):
    """Rows ``[0, n_0)`` from ``parts[0]``, the next ``n_1`` from ``parts[1]``, … (same spaces).

    ``seed(s)`` seeds part k with ``s + 7919 k`` (each part seeds its rows from there). ``get_attr`` and
    ``env_method`` answer from the first part (the task's model, action limits: the same in every part), so
    :func:`pbc_envs.sb3`-level callers that build a controller ``for_env`` see one env.
    """

    def __init__(self, parts: Sequence[VecEnv]) -> None:
        if not parts:
            raise ValueError("ConcatVecEnv needs at least one part")
        first = parts[0]
        for part in parts[1:]:
            if part.observation_space != first.observation_space or part.action_space != first.action_space:
                raise ValueError("ConcatVecEnv: every part must have the same observation and action spaces")
        self.parts = list(parts)
        self.bounds = np.cumsum([0] + [part.num_envs for part in self.parts])
        self.env = getattr(first, "env", None)  # the first native env, for code that reads the task's model
        super().__init__(int(self.bounds[-1]), first.observation_space, first.action_space)

    def _slices(self):
        return [slice(int(a), int(b)) for a, b in zip(self.bounds[:-1], self.bounds[1:], strict=True)]

    def reset(self):
        seeds = list(self._seeds)
        for k, (part, rows) in enumerate(zip(self.parts, self._slices(), strict=True)):
            if seeds[rows.start] is not None:
                part.seed(int(seeds[rows.start]) + 7919 * k)
        observations = np.concatenate([part.reset() for part in self.parts])
        self.reset_infos = [info for part in self.parts for info in part.reset_infos]
        self._reset_seeds()
        return observations

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        for part, rows in zip(self.parts, self._slices(), strict=True):
            part.step_async(actions[rows])

    def step_wait(self):
        results = [part.step_wait() for part in self.parts]
        observations = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        return observations, rewards, dones, infos

    def close(self) -> None:
        for part in self.parts:
            part.close()

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = self.parts[0].get_attr(attr_name, 0)[0]
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for part in self.parts:
            part.set_attr(attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list:
        results = [part.env_method(method_name, *method_args, **method_kwargs)[0] for part in self.parts]
        return [results[0] for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]
