"""Shared machinery of the single-robot envs: argument validation, reset, step skeleton, rendering.

Subclasses only say what the task observes and where the target pose is; the physics comes from
:mod:`pbc_envs.dynamics` and the reward/termination from :mod:`pbc_envs.tasks`.

Every task hook is *batched* over robots (states (N, 5), step counts (N,)): the single env calls them with
N = 1 and the native vector env (:mod:`pbc_envs.vector`) with N robots, so both run the same code. Time is
always ``steps * dt``, which lets the track env read its reference from a cached grid.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from pbc_envs import dynamics, perturbations, tasks, validation
from pbc_envs.dynamics import RobotParams

#: Default episode length in simulated seconds (1200 steps at the default dt = 0.05 s).
EPISODE_SECONDS = 60.0
#: Default bound b of the per-step cost: the reward is −b tanh(c / b) (:func:`pbc_envs.tasks.reward_components`).
COST_BOUND = 10.0

# The shared checks live in pbc_envs.validation; re-exported here, where the envs have always imported them.
check_positive = validation.check_positive
check_non_negative = validation.check_non_negative


#: Largest |θ| of a given initial state and largest ``init_heading_range`` (rad).
MAX_HEADING = 1e6


def check_render_mode(render_mode: Any, allowed: list[str]) -> None:
    """Refuse a ``render_mode`` that is not None or one of ``allowed``."""
    if render_mode is not None and (not isinstance(render_mode, str) or render_mode not in allowed):
        raise ValueError(f"render_mode must be None or one of {allowed}, got {render_mode!r}")


class RobotTaskConfig:
    """Validated arguments common to every robot env (single, vector and formation).

    Raises ``ValueError`` naming the argument when a value is outside its range and ``TypeError`` when it is not a
    number (a string, a bool, a complex number). The ranges (:mod:`pbc_envs.validation`) are physical: dt in
    [1e-4, 1] s, substeps in [1, 1000], arena_size in [1e-3, 1e6] m, velocity_limits in (0, 1e6], heading/effort
    weights in [0, 1e6], cost_bound in (0, 1e12], episode_seconds in (0, 1e7 dt] (at most 1e7 steps),
    observation_noise in [0, 1e6], control_delay in [0, 10000] (or a pair (k_min, k_max) of such); RobotParams
    fields as :data:`pbc_envs.dynamics.PARAM_RANGES`, also for every randomized plant.
    """

    def __init__(
        self,
        dt: float,
        substeps: int,
        params: RobotParams | None,
        nominal_params: RobotParams | None,
        damping: Any,
        action_limits: Any,
        arena_size: float,
        velocity_limits: Any,
        heading_weight: float,
        effort_weight: float,
        cost_bound: float = COST_BOUND,
        observation_noise: Any = 0.0,
        control_delay: int = 0,
        randomization: Any = None,
        episode_seconds: float = EPISODE_SECONDS,
    ) -> None:
        self.dt = check_positive(dt, "dt", "s", minimum=validation.DT_RANGE[0], maximum=validation.DT_RANGE[1])
        self.substeps = validation.check_integer(substeps, "substeps", 1, validation.MAX_SUBSTEPS, "RK4 steps per dt")
        self.params = params if params is not None else RobotParams()
        if not isinstance(self.params, RobotParams):
            raise TypeError(f"params must be a pbc_envs.RobotParams, got {type(self.params).__name__}")
        self.nominal_params = nominal_params if nominal_params is not None else self.params
        if not isinstance(self.nominal_params, RobotParams):
            raise TypeError(f"nominal_params must be a pbc_envs.RobotParams, got {type(self.nominal_params).__name__}")
        self.damping = dynamics.validate_damping(damping)
        self.action_limits = np.asarray(tasks.positive_pair(action_limits, "action_limits", "N, N·m"))
        low, high = validation.ARENA_SIZE_RANGE
        self.arena_size = check_positive(arena_size, "arena_size", "m", minimum=low, maximum=high)
        self.velocity_limits = tasks.positive_pair(
            velocity_limits, "velocity_limits", "m/s, rad/s", maximum=validation.MAX_VELOCITY_LIMIT
        )
        self.heading_weight = check_non_negative(
            heading_weight, "heading_weight", "m² per unit of 2(1 − cos e_θ)", maximum=validation.MAX_REWARD_WEIGHT
        )
        self.effort_weight = check_non_negative(
            effort_weight, "effort_weight", "per unit |a|²", maximum=validation.MAX_REWARD_WEIGHT
        )
        self.cost_bound = check_positive(
            cost_bound, "cost_bound", "reward units per step", maximum=validation.MAX_COST_BOUND
        )
        max_seconds = validation.MAX_EPISODE_STEPS * self.dt
        self.episode_seconds = check_positive(
            episode_seconds,
            "episode_seconds",
            f"s; at most {validation.MAX_EPISODE_STEPS:g} steps of dt = {self.dt:g} s, i.e. {max_seconds:g} s",
            maximum=max_seconds,
        )
        #: Steps of a full episode: the env truncates there, and a failure is charged the steps left to it.
        self.episode_steps = max(1, round(self.episode_seconds / self.dt))
        #: RK4 step length (s).
        self.h = self.dt / self.substeps
        #: The coefficients :func:`pbc_envs.tasks.transition` takes for the nominal plant ``params``/``damping``.
        self.transition_coefficients = self.coefficients_for(self.params, self.damping)
        # Sensor noise, control delay and domain randomization: see pbc_envs.perturbations.
        self.observation_noise = perturbations.validate_noise_std(observation_noise)
        self.control_delay = perturbations.validate_delay(control_delay)
        self.randomization = perturbations.validate_randomization(randomization)
        perturbations.check_randomized_plants(self.params, self.damping, self.randomization)

    def initial_ranges(
        self, position_range: Any, heading_range: Any, velocity_range: Any
    ) -> tuple[float, float, float]:
        """Validated ``init_position_range`` (<= 2 arena_size: a start box around a target inside the arena then
        already covers the whole arena), ``init_heading_range`` (<= 1e6 rad) and ``init_velocity_range``
        (<= min(velocity_limits): a random start never violates the speed bound)."""
        position_unit = f"m; at most 2 arena_size = {2.0 * self.arena_size:g}"
        velocity_unit = f"m/s, rad/s; at most min(velocity_limits) = {min(self.velocity_limits):g}"
        return (
            check_non_negative(position_range, "init_position_range", position_unit, maximum=2.0 * self.arena_size),
            check_non_negative(heading_range, "init_heading_range", "rad", maximum=MAX_HEADING),
            check_non_negative(velocity_range, "init_velocity_range", velocity_unit, maximum=min(self.velocity_limits)),
        )

    def validate_state(self, state: Any, name: str) -> NDArray[np.float64]:
        """A user-given initial state: :func:`pbc_envs.tasks.validate_state` against the arena and speed bounds."""
        return tasks.validate_state(state, name, self.arena_size, self.velocity_limits, MAX_HEADING)

    def sample_plant(self, rng: np.random.Generator, size: int | None = None) -> tuple[RobotParams, NDArray]:
        """Plant parameters and damping for one episode (``size`` robots): ``params``/``damping`` randomized."""
        return perturbations.sample_plant(rng, self.params, self.damping, self.randomization, size)

    def coefficients_for(self, params: RobotParams, damping: NDArray) -> NDArray[np.float64]:
        """The (14,) coefficient vector of :func:`pbc_envs.tasks.transition` (``tasks.TRANSITION_COEFFICIENTS``)
        for one plant (scalar ``params``, ``damping`` (2,))."""
        return np.concatenate(
            [
                self.action_limits,
                dynamics.plant_coefficients(params, damping),
                [self.arena_size, *self.velocity_limits, self.heading_weight, self.effort_weight, self.cost_bound],
            ]
        )

    def transition(
        self,
        states: NDArray,
        applied_actions: NDArray,
        commanded_actions: NDArray,
        targets: NDArray,
        coefficients: NDArray | None = None,
    ):
        """One control period of N robots: :func:`pbc_envs.tasks.transition` (default: the nominal plant)."""
        coefficients = self.transition_coefficients if coefficients is None else coefficients
        return tasks.transition(
            states, applied_actions, commanded_actions, targets, coefficients, self.h, self.substeps
        )

    def robot_observation_bounds(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Bounds of ``[x, y, cos θ, sin θ, v, ω]``."""
        v_max, omega_max = self.velocity_limits
        high = np.array([self.arena_size, self.arena_size, 1.0, 1.0, v_max, omega_max], dtype=np.float32)
        return -high, high

    def step_physics(
        self, state: NDArray, action: NDArray, params: RobotParams | None = None, damping: NDArray | None = None
    ) -> NDArray[np.float64]:
        """Scale normalized actions to u and integrate one control period (plant: ``params``/``damping`` or the
        episode's from :meth:`sample_plant`)."""
        inputs = action * self.action_limits
        params = self.params if params is None else params
        damping = self.damping if damping is None else damping
        return dynamics.rk4_step(state, inputs, params, self.dt, self.substeps, damping)


class ControllerModel:
    """What a controller built with ``Policy.for_env(env)`` may assume, read from the env's ``config``.

    Shared by the single-robot envs and the formation env (the vector envs delegate to their task env).
    """

    config: RobotTaskConfig

    @property
    def nominal_params(self) -> RobotParams:
        return self.config.nominal_params

    @property
    def action_limits(self) -> NDArray[np.float64]:
        return self.config.action_limits

    @property
    def nominal_damping(self) -> NDArray[np.float64]:
        """The controllers assume no damping: R22 is unmodelled."""
        return np.zeros(2)

    @property
    def dt(self) -> float:
        return self.config.dt


class DiffDriveEnv(ControllerModel, gym.Env):
    """Base class of the single-robot envs; see :class:`DiffDriveStabilizeEnv` and :class:`DiffDriveTrackEnv`."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(
        self,
        config: RobotTaskConfig,
        init_position_range: float,
        init_heading_range: float,
        init_velocity_range: float,
        render_mode: str | None,
    ) -> None:
        self.config = config
        self.init_position_range, self.init_heading_range, self.init_velocity_range = config.initial_ranges(
            init_position_range, init_heading_range, init_velocity_range
        )
        check_render_mode(render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, (dynamics.ACTION_DIM,), np.float32)
        low, high = self._observation_bounds()
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self._observation_low, self._observation_high = self.observation_space.low, self.observation_space.high
        self._noise_std = perturbations.broadcast_noise_std(config.observation_noise, low.shape[0])
        self._noisy = bool(self._noise_std.any())
        self._action_delay = perturbations.ActionDelay(config.control_delay, (dynamics.ACTION_DIM,))
        #: The plant of the current episode (differs from config.params under domain randomization).
        self.plant_params, self.plant_damping = config.params, config.damping
        self._coefficients = config.transition_coefficients
        self.state = np.zeros(dynamics.STATE_DIM)
        self.time = 0.0
        self._steps = 0
        self._renderer = None
        self._path: list[NDArray] = []

    # --- what a task defines (batched over robots; ``steps`` are step counts, time = steps * dt) ----------
    def _observation_bounds(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        raise NotImplementedError

    def _observe(self, states: NDArray, steps: NDArray, low: NDArray, high: NDArray) -> NDArray[np.float32]:
        """Observations (N, obs_dim) float32 without noise, clipped to ``[low, high]``."""
        raise NotImplementedError

    def _targets(self, steps: NDArray) -> NDArray[np.float64]:
        """Target poses (N, 3) at times ``steps * dt``."""
        raise NotImplementedError

    def _sample_initial_states(self, rngs) -> NDArray[np.float64]:
        """Initial states (N, 5), row i drawn from ``rngs[i]`` exactly as the single env draws its one."""
        raise NotImplementedError

    def _sample_initial_state(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """One initial state (5,) drawn from ``rng``."""
        return self._sample_initial_states((rng,))[0]

    def _task_info(self, states: NDArray, steps: NDArray) -> dict[str, NDArray]:
        """Task-specific info entries, each an array with leading axis N."""
        return {}

    def _task_truncated(self, steps: NDArray) -> NDArray[np.bool_] | None:
        """Task-specific truncation at times ``steps * dt`` (N,), or None for never."""
        return None

    # --- batched step/reset, shared with the native vector env -------------------------------------------
    def _batch_step(self, states: NDArray, applied: NDArray, commanded: NDArray, steps: NDArray, coefficients: NDArray):
        """Advance N robots one period; ``steps`` are the step counts *after* the step.

        ``applied`` actions drive the plant, ``commanded`` ones enter the effort term (they differ under a
        control delay). Returns ``(new_states, rewards, flags, energies, truncated_by_task)``, see
        :func:`pbc_envs.tasks.transition`.
        """
        config = self.config
        new_states, rewards, flags, energies = config.transition(
            states, applied, commanded, self._targets(steps), coefficients
        )
        rewards -= tasks.failure_charge(flags[:, 0], steps, config.episode_steps, config.cost_bound)
        truncated = steps >= config.episode_steps
        by_task = self._task_truncated(steps)
        return new_states, rewards, flags, energies, truncated if by_task is None else truncated | by_task

    def _batch_observation(self, states: NDArray, steps: NDArray, rngs) -> NDArray[np.float32]:
        """Observations (N, obs_dim), with sensor noise drawn from ``rngs[i]`` for robot i, then clipped."""
        if not self._noisy:
            return self._observe(states, steps, self._observation_low, self._observation_high)
        unbounded = np.full(self._observation_low.shape, np.inf, dtype=np.float32)
        raw = self._observe(states, steps, -unbounded, unbounded)
        noisy = [
            perturbations.add_observation_noise(rng, row, self._noise_std) for rng, row in zip(rngs, raw, strict=True)
        ]
        return np.clip(np.stack(noisy), self._observation_low, self._observation_high)

    def _batch_info(self, states: NDArray, steps: NDArray, energies: NDArray, flags: NDArray | None) -> dict:
        """Per-robot info arrays: state, time, energy, the three failure flags and the task's entries."""
        if flags is None:  # at reset
            flags = np.zeros((states.shape[0], 4), dtype=np.bool_)
        info = {
            "state": states.copy(),
            "time": steps * self.config.dt,
            "energy": energies,
            "diverged": flags[:, 1],
            "out_of_arena": flags[:, 2],
            "speed_limit": flags[:, 3],
        }
        info.update(self._task_info(states, steps))
        return info

    def _reset_robots(self, rngs, states: Any = None) -> tuple[NDArray, list, NDArray | None]:
        """Episode starts of N robots: ``(states (N, 5), plants [(params, damping)] * N, coefficients)``.

        Robot i draws from ``rngs[i]`` in this order: its initial state (unless ``states`` gives them, (N, 5),
        already validated with ``config.validate_state``),
        then its randomized plant (then, in the caller, its control delay: :meth:`_sample_delays`). ``coefficients``
        is (N, 14), or None for the nominal plant (no randomization).
        """
        # Given states were validated by the caller's reset, before it changed anything.
        states = self._sample_initial_states(rngs) if states is None else np.stack(states).astype(np.float64)
        if not self.config.randomization:  # nothing drawn: every robot has the nominal plant
            plants, coefficients = [(self.config.params, self.config.damping)] * len(rngs), None
        else:
            plants = [self.config.sample_plant(rng) for rng in rngs]
            coefficients = np.stack([self.config.coefficients_for(params, damping) for params, damping in plants])
        return states, plants, coefficients

    def _sample_delays(self, rngs) -> NDArray[np.int64]:
        """Each robot's control delay for the new episode, drawn from ``rngs[i]`` after its plant (a fixed delay
        draws nothing)."""
        return np.array([perturbations.sample_delays(rng, self.config.control_delay) for rng in rngs])

    def _reset_robot(self, rng: np.random.Generator, state: Any = None):
        """One robot's episode start: ``(state (5,), plant params, plant damping, coefficients (14,))``.

        Draws from ``rng`` in this order: the initial state (unless given), then the randomized plant.
        """
        states, plants, coefficients = self._reset_robots((rng,), None if state is None else (state,))
        coefficients = self.config.transition_coefficients if coefficients is None else coefficients[0]
        return states[0], *plants[0], coefficients

    # --- the Gymnasium API ------------------------------------------------------------------------
    def _single_info(self, energies: NDArray, flags: NDArray | None) -> dict[str, Any]:
        info = self._batch_info(self.state[None], np.array([self._steps]), energies, flags)
        return {key: (value.item() if value.ndim == 1 else value[0].copy()) for key, value in info.items()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        # Everything is checked before anything changes (the generator included): a refused reset leaves the env
        # exactly as it was.
        seed = validation.check_seed(seed)
        state = validation.reset_options(options, ("state",)).get("state")
        if state is not None:
            state = self.config.validate_state(state, "options['state']")
        super().reset(seed=seed)
        self.time = 0.0
        self._steps = 0
        self.state, self.plant_params, self.plant_damping, self._coefficients = self._reset_robot(self.np_random, state)
        self._action_delay.reset()
        self._action_delay.set_delays(self._sample_delays((self.np_random,))[0])
        self._path = [self.state[:2].copy()]
        if self.render_mode == "human":
            self.render()
        states, steps = self.state[None], np.zeros(1, dtype=np.int64)
        energies = dynamics.kinetic_energy(states[:, 3], states[:, 4], self._coefficients[3], self._coefficients[4])
        observation = self._batch_observation(states, steps, (self.np_random,))[0]
        return observation, self._single_info(energies, None)

    def step(self, action):
        commanded = tasks.validate_action(action)
        applied = self._action_delay.push(commanded)
        steps = np.array([self._steps + 1])
        states, rewards, flags, energies, truncated = self._batch_step(
            self.state[None], applied[None], commanded[None], steps, self._coefficients
        )
        self._steps += 1
        self.time = self._steps * self.config.dt
        self.state = states[0]
        if self.render_mode is not None:  # the drawn path; render() needs a render_mode
            self._path.append(self.state[:2].copy())
            if self.render_mode == "human":
                self.render()
        observation = self._batch_observation(states, steps, (self.np_random,))[0]
        info = self._single_info(energies, flags)
        return observation, rewards.item(), bool(flags[0, 0]), bool(truncated[0]), info

    def _render_reference(self) -> tuple[NDArray | None, NDArray | None]:
        """(reference path points, target pose) drawn under the robot."""
        return None, self._targets(np.array([self._steps]))[0]

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        from pbc_envs.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, extent=self._render_extent(), fps=self.metadata["render_fps"])
        reference_path, target = self._render_reference()
        return self._renderer.draw(
            poses=self.state[None, :3],
            paths=[np.asarray(self._path)],
            targets=None if target is None else target[None],
            reference_path=reference_path,
            time=self.time,
        )

    def _render_extent(self) -> float:
        return min(self.config.arena_size, 4.0)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
