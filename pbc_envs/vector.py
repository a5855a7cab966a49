"""Native vector versions of the single-robot envs: N robots in one (N, 5) array, one compiled step.

``gym.make_vec("pbc_envs/DiffDriveTrack-v2", num_envs=N, vectorization_mode="vector_entry_point")`` builds a
:class:`DiffDriveVectorEnv` around one task object of :mod:`pbc_envs.robot_tasks`, built from the *same*
keyword arguments as the single env's: the task defines observation, target, initial-state distribution, info
and perturbations, and its batched methods are called here with N robots, so any argument the single env
accepts works here and no equation exists twice.

Semantics, equal to ``SyncVectorEnv`` over single envs wrapped in ``TimeLimit``:

* ``metadata["autoreset_mode"] = AutoresetMode.NEXT_STEP``: the step after an env terminated or truncated
  resets it (its action is ignored, reward 0, flags false, ``info`` that of the reset).
* Truncation counted per env: the task's own (``episode_seconds``, the reference leaving the arena) and, if given,
  after ``max_episode_steps``.
* Seeds: ``reset(seed=s)`` gives env ``i`` the generator ``np_random(s + i)`` (a list of seeds: one each), so env
  ``i`` reproduces the single env reset with ``seed=s + i`` step for step, autoresets included.
* ``info``: one array per key with a leading axis N (``state``, ``time``, ``energy``, the failure flags and the
  task's entries) and Gymnasium's ``_key`` masks (all true).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from pbc_envs import dynamics, perturbations, validation
from pbc_envs.robot_tasks import RobotTask, StabilizeTask, TrackTask

__all__ = ["DiffDriveVectorEnv", "DiffDriveStabilizeVectorEnv", "DiffDriveTrackVectorEnv", "RowGenerators"]


def broadcast_batch_space(space: gym.spaces.Box, n: int) -> gym.spaces.Box:
    """Gymnasium's ``batch_space(space, n)`` whose bound arrays are read-only broadcasts of the single space's
    (equal values, no n copies: at 4096 envs the copies were 200 B per env, more than a robot's whole state)."""
    batched = batch_space(space, n)
    assert isinstance(batched, gym.spaces.Box)
    for name in ("low", "high", "bounded_below", "bounded_above"):
        setattr(batched, name, np.broadcast_to(getattr(space, name), (n, *space.shape)))
    return batched


class RowGenerators:
    """Env i's generator ``np_random(seeds[i])`` for every env, kept as its PCG64 state (two 128-bit integers,
    about 100 B per env) instead of a ``Generator`` object (about 830 B with its bit generator and its lock: most of
    a 4096-env vector env's memory). :meth:`lease` hands out generators for some rows and keeps the states they end
    in, so every row draws exactly the numbers its own generator would.

    Args:
        seeds: One seed (int or None) per env, as for ``gymnasium.utils.seeding.np_random``.
        persistent: Keep the ``Generator`` objects instead (for envs that draw from every row at every step,
            i.e. with sensor noise, where re-creating them each step would cost more than their memory).
    """

    #: Scratch generators kept between leases (a larger lease builds the rest and drops them after).
    POOL = 64

    def __init__(self, seeds: Sequence[int | None], persistent: bool = False) -> None:
        generators = [seeding.np_random(seed)[0] for seed in seeds]
        self._generators = generators if persistent else None
        #: Per env: the PCG64 state and increment, and its buffered 32 bits (``has_uint32``, ``uinteger``).
        self._states: list[int] = [0] * len(seeds)
        self._increments: list[int] = [0] * len(seeds)
        self._buffered: list[tuple[int, int]] = [(0, 0)] * len(seeds)
        self._pool: list[np.random.Generator] = []
        if not persistent:
            for row, generator in enumerate(generators):
                self._store(row, generator)

    def __len__(self) -> int:
        return len(self._states)

    def _store(self, row: int, generator: np.random.Generator) -> None:
        state = generator.bit_generator.state
        self._states[row], self._increments[row] = state["state"]["state"], state["state"]["inc"]
        buffered = (state["has_uint32"], state["uinteger"])
        self._buffered[row] = (0, 0) if buffered == (0, 0) else buffered  # one shared tuple for the common case

    def _load(self, row: int, generator: np.random.Generator) -> np.random.Generator:
        has_uint32, uinteger = self._buffered[row]
        generator.bit_generator.state = {
            "bit_generator": "PCG64",
            "state": {"state": self._states[row], "inc": self._increments[row]},
            "has_uint32": has_uint32,
            "uinteger": uinteger,
        }
        return generator

    @contextlib.contextmanager
    def lease(self, rows: Sequence[int] | NDArray[np.intp]) -> Iterator[list[np.random.Generator]]:
        """The generators of ``rows`` (in that order; a repeated row gets the same generator); on exit the rows
        keep the states the draws left. Leases may nest (each takes its own scratch generators)."""
        if self._generators is not None:
            yield [self._generators[row] for row in rows]
            return
        rows = [int(row) for row in rows]
        unique = list(dict.fromkeys(rows))
        scratch = [self._pool.pop() if self._pool else np.random.Generator(np.random.PCG64(0)) for _ in unique]
        by_row = {row: self._load(row, generator) for row, generator in zip(unique, scratch, strict=True)}
        try:
            yield [by_row[row] for row in rows]
        finally:
            for row, generator in by_row.items():
                self._store(row, generator)
            self._pool.extend(scratch[: max(0, self.POOL - len(self._pool))])


class DiffDriveVectorEnv(VectorEnv):
    """N independent robots of one single-robot task, stepped together.

    Args:
        task_class: The task (:class:`~pbc_envs.robot_tasks.StabilizeTask` or :class:`~pbc_envs.robot_tasks.TrackTask`).
        num_envs: Number of robots N ≥ 1.
        max_episode_steps: Steps after which an episode is truncated (≥ 1; default: the task's ``episode_seconds``).
        **kwargs: Keyword arguments of the task, i.e. of the single env (``render_mode`` is not supported).

    Attributes:
        task: The task object whose batched methods the env calls.
        states: (N, 5) robot states. steps: (N,) steps since each env's reset.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, task_class: type[RobotTask], num_envs: int, max_episode_steps: int | None = None, **kwargs):
        if (
            isinstance(num_envs, (bool, np.bool_))
            or not isinstance(num_envs, (int, np.integer))
            or not 1 <= num_envs <= validation.MAX_ROBOTS
        ):
            raise ValueError(f"num_envs must be an integer in [1, {validation.MAX_ROBOTS}], got {num_envs!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, (bool, np.bool_))
            or not isinstance(max_episode_steps, (int, np.integer))
            or not 1 <= max_episode_steps <= validation.MAX_EPISODE_STEPS
        ):
            raise ValueError(
                f"max_episode_steps must be None or an integer in [1, {validation.MAX_EPISODE_STEPS}], "
                f"got {max_episode_steps!r}"
            )
        if kwargs.pop("render_mode", None) is not None:
            raise ValueError("render_mode must be None for the native vector env (render a single env instead)")
        self.task = task_class(**kwargs)
        self.num_envs = int(num_envs)
        self.max_episode_steps = self.task.config.episode_steps if max_episode_steps is None else int(max_episode_steps)
        self.single_observation_space = gym.spaces.Box(
            self.task.observation_low, self.task.observation_high, dtype=np.float32
        )
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (dynamics.ACTION_DIM,), np.float32)
        self.observation_space = broadcast_batch_space(self.single_observation_space, self.num_envs)
        self.action_space = broadcast_batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        config = self.task.config
        self.states = np.zeros((self.num_envs, config.state_dim))
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        # Without randomization every env has the nominal plant: one (14,) row serves all (a read-only broadcast, no
        # per-env copy), and the kernel gets that row.
        shared = config.transition_coefficients
        self.coefficients = (
            np.tile(shared, (self.num_envs, 1))
            if config.randomization
            else np.broadcast_to(shared, (self.num_envs, shared.shape[0]))
        )
        self._step_coefficients = self.coefficients if config.randomization else shared
        self._action_delay = perturbations.ActionDelay(config.control_delay, (self.num_envs, dynamics.ACTION_DIM))
        self._rngs: RowGenerators | None = None
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._was_reset = False
        self._observations: NDArray[np.float32] | None = None
        # Gymnasium's ``info["_key"]`` masks: every key is set for every env, so one read-only array serves all.
        self._all_envs = np.ones(self.num_envs, dtype=np.bool_)
        self._all_envs.flags.writeable = False

    def __getattr__(self, name: str) -> Any:
        # Task attributes a policy may read (``nominal_params``, ``action_limits``, ``nominal_damping``, ``dt``,
        # ``phase_frequency``, ``reference``), as on the single env; only public names.
        if name.startswith("_") or name == "task":
            raise AttributeError(name)
        return getattr(self.task, name)

    @property
    def plant_coefficients(self) -> NDArray[np.float64]:
        """Each env's plant for its episode as coefficient rows (N, ·) (read-only copy; ``config.plant_terms`` names
        the entries), as the single env's ``plant_coefficients``."""
        rows = np.array(self.coefficients)
        rows.flags.writeable = False
        return rows

    @property
    def env_generators(self) -> RowGenerators:
        """The per-env generators (env ``i`` draws its initial states, plants and sensor noise from row ``i``;
        :meth:`RowGenerators.lease` hands them out)."""
        if self._rngs is None:
            self._seed(None)
        assert self._rngs is not None
        return self._rngs

    def _check_seed(self, seed: Any) -> int | list[int | None] | None:
        """``seed``: None, an int >= 0 or a list of ``num_envs`` of them (else ``TypeError``/``ValueError``)."""
        if seed is None or isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
            return validation.check_seed(seed)
        if not isinstance(seed, (list, tuple)) or len(seed) != self.num_envs:
            raise ValueError(f"seed must be an int, None or a list of {self.num_envs} seeds, got {seed!r}")
        return [validation.check_seed(entry, f"seed[{index}]") for index, entry in enumerate(seed)]

    def _seed(self, seed: int | list[int | None] | None) -> None:
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int, None or a list of {self.num_envs} seeds, got {len(seeds)}")
        self._rngs = RowGenerators(seeds, persistent=self.task.noisy)
        self._np_random, self._np_random_seed = seeding.np_random(seeds[0])

    def _reset_rows(self, rows: NDArray[np.intp], states: NDArray | None) -> None:
        if rows.size == 0:
            return
        with self.env_generators.lease(rows) as rngs:
            new_states, _, coefficients, delays = self.task.start(rngs, states)
        self.states[rows] = new_states
        if coefficients is not None:
            self.coefficients[rows] = coefficients
        mask = self._row_mask(rows)
        self._action_delay.reset(mask)
        self._action_delay.set_delays(delays, mask)
        self.steps[rows] = 0

    def _observe(self, rows: NDArray[np.intp]) -> NDArray[np.float32]:
        """Observations of ``rows``; only a noisy task draws (from the rows' generators)."""
        if not self.task.noisy:
            if rows.size == self.num_envs:
                return self.task.observation(self.states, self.steps, ())
            return self.task.observation(self.states[rows], self.steps[rows], ())
        with self.env_generators.lease(rows) as rngs:
            return self.task.observation(self.states[rows], self.steps[rows], rngs)

    def _row_mask(self, rows: NDArray[np.intp]) -> NDArray[np.bool_]:
        mask = np.zeros(self.num_envs, dtype=np.bool_)
        mask[rows] = True
        return mask

    def _energies(self, rows: NDArray | slice) -> NDArray[np.float64]:
        return self.task.energies(self.states[rows], self.coefficients[rows])

    def _finish(self, observations: NDArray, info: dict) -> tuple[NDArray, dict]:
        for key in list(info):
            info["_" + key] = self._all_envs
        return observations, info

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset every env (or those in ``options["reset_mask"]``); ``options["state"]``: (5,) or (N, 5)."""
        # Everything is checked before anything changes (the generators included): a refused reset leaves the
        # env exactly as it was.
        options = validation.reset_options(options, ("state", "reset_mask"))
        mask = options.get("reset_mask")
        if mask is None:
            mask = np.ones(self.num_envs, dtype=np.bool_)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), "
                    f"got {mask.dtype} shape {mask.shape}"
                )
        rows = np.flatnonzero(mask)
        states = options.get("state")
        if states is not None:
            expected = f"shape (5,) or ({rows.size}, 5) = [x, y, theta, v, omega] per reset env"
            states = validation.real_array(states, "options['state']", expected)
            if states.shape == (dynamics.STATE_DIM,):
                states = np.broadcast_to(states, (rows.size, dynamics.STATE_DIM))
            if states.shape != (rows.size, dynamics.STATE_DIM):
                raise ValueError(f"options['state'] must have {expected}, got shape {states.shape}")
            states = np.array([self.task.config.validate_state(row, "options['state']") for row in states])
            states = states.reshape(rows.size, dynamics.STATE_DIM)
        if seed is not None or self._rngs is None:
            self._seed(self._check_seed(seed))
        self._reset_rows(rows, states)
        self._autoreset[rows] = False
        self._was_reset = True
        if rows.size == self.num_envs or self._observations is None:
            self._observations = self._observe(np.arange(self.num_envs))
        else:  # a partial reset leaves the other envs' observations (and their generators) untouched
            self._observations = self._observations.copy()
            self._observations[rows] = self._observe(rows)
        observations = self._observations
        info = self.task.step_info(self.states, self.steps, self._energies(slice(None)), None)
        return self._finish(observations, info)

    def step(self, actions):
        """Step every env; envs that ended on the previous step are reset instead (their action is ignored)."""
        if not self._was_reset:
            raise gym.error.ResetNeeded("Cannot call step() before reset()")
        commanded = validation.validate_action(actions, (self.num_envs,))
        applied = self._action_delay.push(commanded)
        next_steps = self.steps + 1
        states, rewards, flags, energies, task_truncated = self.task.step(
            self.states, applied, commanded, next_steps, self._step_coefficients
        )
        self.states, self.steps = states, next_steps
        terminated = flags[:, 0].copy()
        truncated = self.steps >= self.max_episode_steps
        if task_truncated is not None:
            truncated |= task_truncated
        reset_rows = np.flatnonzero(self._autoreset)
        if reset_rows.size:
            self._reset_rows(reset_rows, None)
            rewards[reset_rows] = 0.0
            flags[reset_rows] = False
            terminated[reset_rows] = False
            truncated[reset_rows] = False
            energies[reset_rows] = self._energies(reset_rows)
        self._autoreset = terminated | truncated
        observations = self._observations = self._observe(np.arange(self.num_envs))
        info = self.task.step_info(self.states, self.steps, energies, flags)
        observations, info = self._finish(observations, info)
        return observations, rewards, terminated, truncated, info


class DiffDriveStabilizeVectorEnv(DiffDriveVectorEnv):
    """Native vector :class:`~pbc_envs.envs.stabilize.DiffDriveStabilizeEnv` (same keyword arguments)."""

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any) -> None:
        super().__init__(StabilizeTask, num_envs, max_episode_steps, **kwargs)


class DiffDriveTrackVectorEnv(DiffDriveVectorEnv):
    """Native vector :class:`~pbc_envs.envs.track.DiffDriveTrackEnv` (same keyword arguments)."""

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any) -> None:
        super().__init__(TrackTask, num_envs, max_episode_steps, **kwargs)
