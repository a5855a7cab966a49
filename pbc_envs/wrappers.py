"""Opt-in sensed observations: the paper's observation with a robot's encoder and IMU readings appended.

:class:`SensedObservation` (a Gymnasium wrapper of a single-robot env) and :class:`SensedVectorObservation` (a
Gymnasium vector wrapper of the native vector env) append the reading of :class:`pbc_envs.sensors.Sensors` to each
observation:

.. code-block:: text

    [o (the env's own columns, unchanged), e_L, e_R, ω_gyro, a_x, a_y]

(encoders m/s, gyro rad/s, specific force m/s²; a block that ``Sensors`` leaves out is absent). The readings come
from ``info["state"]`` and the previous step's state with the true plant of the episode (its mass-centre offset d
and track l), through the pure functions of :mod:`pbc_envs.sensors`; the env, its physics, its ``info`` and its
random numbers are untouched, so the first columns are the unwrapped env's observation bit for bit. Sensor noise
comes from the wrapper's own generator, seeded from the reset seed (env ``i`` of the vector wrapper from
``seed + i``, so it reproduces the single wrapper reset with ``seed + i``). Bounds: the env's, then ± each
sensor's range. A controller that reads the paper's observation (the PBC) must be given the first columns only.

Example:
    >>> import gymnasium as gym, pbc_envs
    >>> from pbc_envs.wrappers import SensedObservation
    >>> env = SensedObservation(gym.make("pbc_envs/DiffDriveTrack-v2", traction=pbc_envs.Traction(mu=6.0)))
    >>> observation, info = env.reset(seed=0)
    >>> observation.shape
    (25,)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorWrapper
from numpy.typing import NDArray

from pbc_envs import _kernels, validation
from pbc_envs import sensors as sensing
from pbc_envs.envs.base import DiffDriveEnv
from pbc_envs.sensors import Sensors
from pbc_envs.vector import DiffDriveVectorEnv, broadcast_batch_space

__all__ = ["SensedObservation", "SensedVectorObservation", "sensed_space", "noise_generator"]

#: Spawn key of the sensors' noise stream (independent of the env's own generator with the same seed).
NOISE_STREAM = 0x5E45


def sensed_space(space: gym.spaces.Box, sensors: Sensors) -> gym.spaces.Box:
    """``space`` (the env's observation box) with the sensors' columns appended, bounded by ± their ranges."""
    limits = sensors.limits().astype(np.float32)
    low = np.concatenate([np.asarray(space.low, np.float32), -limits])
    high = np.concatenate([np.asarray(space.high, np.float32), limits])
    return gym.spaces.Box(low, high, dtype=np.float32)


def noise_generator(seed: int | None) -> np.random.Generator:
    """The sensors' noise generator for a reset with ``seed`` (None: fresh entropy)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(NOISE_STREAM,)))


def _check_sensors(sensors: Sensors | None) -> Sensors:
    sensors = Sensors() if sensors is None else sensors
    if not isinstance(sensors, Sensors):
        raise validation.ArgumentTypeError(f"sensors must be None or a pbc_envs.Sensors, got {sensors!r}")
    return sensors


def _noisy(reading: NDArray, sensors: Sensors, generators: Sequence[np.random.Generator]) -> NDArray:
    """``reading`` (N, k) plus each row's white noise from its generator, saturated at the ranges again."""
    std = sensors.noise_std()
    noise = np.stack([generator.standard_normal(std.shape) for generator in generators]) * std
    limits = sensors.limits()
    return np.clip(reading + noise, -limits, limits)


class SensedObservation(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """A single-robot env (``DiffDriveStabilize-v2`` / ``DiffDriveTrack-v2``, wrappers allowed) whose observation
    carries the sensor reading of ``sensors`` (default :class:`~pbc_envs.sensors.Sensors`: encoders and IMU,
    noise-free) after its own columns (see the module docstring).

    Args:
        env: The env.
        sensors: Which sensors, their ranges and noise.
    """

    def __init__(self, env: gym.Env, sensors: Sensors | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, sensors=sensors)
        super().__init__(env)
        if not isinstance(env.unwrapped, DiffDriveEnv):
            raise TypeError(f"env must be a pbc_envs single-robot env, got {type(env.unwrapped).__name__}")
        self.sensors = _check_sensors(sensors)
        space = env.observation_space
        assert isinstance(space, gym.spaces.Box)
        #: Columns of the wrapped env's own observation (the PBC's input).
        self.env_observation_dim = int(space.shape[0])
        self.observation_space = sensed_space(space, self.sensors)
        self._previous: NDArray[np.float64] | None = None
        self._generator: np.random.Generator | None = None

    def _sense(self, observation: NDArray, state: NDArray) -> NDArray[np.float32]:
        base = self.env.unwrapped
        assert isinstance(base, DiffDriveEnv) and self._previous is not None
        params = base.plant_params
        reading = sensing.readings(self._previous, state, params.d, params.l, base.dt, self.sensors)
        if self.sensors.noisy:
            assert self._generator is not None
            reading = _noisy(reading[None], self.sensors, [self._generator])[0]
        self._previous = np.array(state, dtype=np.float64)
        return np.concatenate([np.asarray(observation, np.float32), reading.astype(np.float32)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        observation, info = self.env.reset(seed=seed, options=options)
        if seed is not None or self._generator is None:
            self._generator = noise_generator(seed)
        self._previous = np.array(info["state"], dtype=np.float64)
        return self._sense(observation, info["state"]), info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        return self._sense(observation, info["state"]), reward, terminated, truncated, info


class SensedVectorObservation(VectorWrapper):
    """:class:`SensedObservation` for the native vector env (``gym.make_vec(..., vectorization_mode=
    "vector_entry_point")``): every row's reading from its own ``info["state"]``, previous state and plant (a row
    reset by the next-step autoreset, or by ``options["reset_mask"]``, starts afresh: zero specific force).

    Args:
        env: The native vector env (Gymnasium vector wrappers allowed).
        sensors: Which sensors, their ranges and noise.
    """

    def __init__(self, env: gym.vector.VectorEnv, sensors: Sensors | None = None) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, DiffDriveVectorEnv):
            raise TypeError(f"env must be a pbc_envs native vector env, got {type(base).__name__}")
        self.sensors = _check_sensors(sensors)
        single = env.single_observation_space
        assert isinstance(single, gym.spaces.Box)
        self.env_observation_dim = int(single.shape[0])
        self.single_observation_space = sensed_space(single, self.sensors)
        self.observation_space = broadcast_batch_space(self.single_observation_space, self.num_envs)
        self._d_column = _kernels.COEFFICIENT_FIELDS.index("d")
        self._previous: NDArray[np.float64] | None = None
        self._readings = np.zeros((self.num_envs, self.sensors.dim))
        self._ended = np.zeros(self.num_envs, dtype=np.bool_)
        self._generators: list[np.random.Generator] | None = None

    def _read(self, previous: NDArray, states: NDArray, rows: NDArray[np.intp]) -> NDArray[np.float64]:
        base = self.env.unwrapped
        assert isinstance(base, DiffDriveVectorEnv)
        d = np.asarray(base.coefficients)[rows, self._d_column]
        reading = sensing.readings(previous, states, d, base.task.config.params.l, base.dt, self.sensors)
        if self.sensors.noisy:
            assert self._generators is not None
            reading = _noisy(reading, self.sensors, [self._generators[row] for row in rows])
        return reading

    def _seed(self, seed: Any) -> None:
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = [None if seed is None else int(seed) + row for row in range(self.num_envs)]
        else:
            seeds = list(seed)
        self._generators = [noise_generator(entry) for entry in seeds]

    def _observations(self, observations: NDArray) -> NDArray[np.float32]:
        return np.concatenate([np.asarray(observations, np.float32), self._readings.astype(np.float32)], axis=1)

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None):
        observations, info = self.env.reset(seed=seed, options=options)
        mask = (options or {}).get("reset_mask")
        rows = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        if self.sensors.noisy and (seed is not None or self._generators is None):
            self._seed(seed)
        states = np.asarray(info["state"], dtype=np.float64)
        if self._previous is None:
            self._previous = states.copy()
        self._previous[rows] = states[rows]
        self._ended[rows] = False
        self._readings[rows] = self._read(states[rows], states[rows], rows)
        return self._observations(observations), info

    def step(self, actions):
        if self._previous is None:
            raise gym.error.ResetNeeded("Cannot call step() before reset()")
        observations, rewards, terminated, truncated, info = self.env.step(actions)
        states = np.asarray(info["state"], dtype=np.float64)
        previous = np.where(self._ended[:, None], states, self._previous)  # next-step autoreset rows start afresh
        self._readings = self._read(previous, states, np.arange(self.num_envs))
        self._previous = states.copy()
        self._ended = np.asarray(terminated | truncated, dtype=np.bool_)
        return self._observations(observations), rewards, terminated, truncated, info
