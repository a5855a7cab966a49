"""Bridge from the native vector envs to stable-baselines3, which does not consume Gymnasium vector envs.

:class:`SB3VecEnvAdapter` exposes a :class:`pbc_envs.vector.DiffDriveVectorEnv` as an SB3 ``VecEnv`` with SB3's
conventions: an env that terminates or truncates is reset in the same ``step_wait`` call (the returned
observation is the new episode's first one), ``infos[i]["terminal_observation"]`` holds the last observation
of the finished episode and ``infos[i]["TimeLimit.truncated"]`` says it was cut by the time limit (or by the
task). Example::

    import gymnasium as gym, pbc_envs
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize
    from pbc_envs.sb3 import SB3VecEnvAdapter

    venv = gym.make_vec("pbc_envs/DiffDriveTrack-v2", num_envs=64, vectorization_mode="vector_entry_point")
    env = VecNormalize(VecMonitor(SB3VecEnvAdapter(venv)))
    PPO("MlpPolicy", env).learn(100_000)

Requires the ``train`` extra (stable-baselines3).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from pbc_envs.vector import DiffDriveVectorEnv

__all__ = ["SB3VecEnvAdapter"]


class SB3VecEnvAdapter(VecEnv):
    """An SB3 ``VecEnv`` over a native pbc_envs vector env.

    Args:
        env: The native vector env (e.g. from ``gym.make_vec(..., vectorization_mode="vector_entry_point")``).
        info_keys: Keys of the vector env's per-env info arrays to copy into each env's SB3 info dict
            (default none: building N dicts per step is the adapter's main cost).
    """

    def __init__(self, env: DiffDriveVectorEnv, info_keys: Sequence[str] = ()) -> None:
        base = env.unwrapped
        if not isinstance(base, DiffDriveVectorEnv):
            raise TypeError(f"env must be a pbc_envs native vector env, got {type(base).__name__}")
        self.env = env
        self.info_keys = tuple(info_keys)
        self._actions: np.ndarray | None = None
        # the (possibly wrapped, e.g. pbc_envs.wrappers.SensedVectorObservation) env's spaces
        super().__init__(base.num_envs, env.single_observation_space, env.single_action_space)

    def reset(self) -> VecEnvObs:
        seeds = list(self._seeds)
        seed = None if all(s is None for s in seeds) else seeds
        options = [dict(option) for option in self._options]
        if any(option != options[0] for option in options):
            raise ValueError("SB3VecEnvAdapter: set_options must give every env the same options (one batched reset)")
        observations, info = self.env.reset(seed=seed, options=options[0] or None)
        self.reset_infos = self._infos(info)
        self._reset_seeds()
        self._reset_options()
        return observations

    def _infos(self, info: dict[str, Any]) -> list[dict[str, Any]]:
        return [{key: info[key][index] for key in self.info_keys} for index in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, terminated, truncated, info = self.env.step(self._actions)
        dones = terminated | truncated
        infos = self._infos(info)
        for index in np.flatnonzero(dones):
            infos[index]["terminal_observation"] = observations[index]
            infos[index]["TimeLimit.truncated"] = bool(truncated[index] and not terminated[index])
        if dones.any():
            observations, reset_info = self.env.reset(options={"reset_mask": dones})
            for index in np.flatnonzero(dones):
                self.reset_infos[index] = {key: reset_info[key][index] for key in self.info_keys}
        return observations, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.env.close()

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.env.unwrapped, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.env.unwrapped, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list:
        result = getattr(self.env.unwrapped, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]
