"""Shared machinery of the single-robot envs: argument validation, reset, step skeleton, rendering.

Subclasses only say what the task observes and where the target pose is; the physics comes from
:mod:`pbc_envs.dynamics` and the reward/termination from :mod:`pbc_envs.tasks`.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from pbc_envs import dynamics, perturbations, tasks
from pbc_envs.dynamics import RobotParams


def check_positive(value: float, name: str, unit: str, allow_inf: bool = False) -> float:
    """Return ``value`` as float if it is > 0 (and finite unless ``allow_inf``), else raise naming ``name``."""
    try:
        number = float(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a number > 0 ({unit}), got {value!r}") from error
    if not number > 0 or math.isnan(number) or (math.isinf(number) and not allow_inf):
        raise ValueError(f"{name} must be a finite number > 0 ({unit}), got {value!r}")
    return number


def check_non_negative(value: float, name: str, unit: str) -> float:
    """Return ``value`` as float if it is finite and >= 0, else raise naming ``name``."""
    try:
        number = float(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a number >= 0 ({unit}), got {value!r}") from error
    if not (math.isfinite(number) and number >= 0):
        raise ValueError(f"{name} must be a finite number >= 0 ({unit}), got {value!r}")
    return number


class RobotTaskConfig:
    """Validated arguments common to every robot env (single, vector and formation).

    Raises ``ValueError`` naming the argument when a value is outside its range.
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
        failure_penalty: float,
        observation_noise: Any = 0.0,
        control_delay: int = 0,
        randomization: Any = None,
    ) -> None:
        self.dt = check_positive(dt, "dt", "s")
        if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.substeps = int(substeps)
        self.params = params if params is not None else RobotParams()
        if not isinstance(self.params, RobotParams):
            raise TypeError(f"params must be a pbc_envs.RobotParams, got {type(self.params).__name__}")
        self.nominal_params = nominal_params if nominal_params is not None else self.params
        if not isinstance(self.nominal_params, RobotParams):
            raise TypeError(f"nominal_params must be a pbc_envs.RobotParams, got {type(self.nominal_params).__name__}")
        self.damping = dynamics.validate_damping(damping)
        self.action_limits = np.asarray(tasks.positive_pair(action_limits, "action_limits", "N, N·m"))
        self.arena_size = check_positive(arena_size, "arena_size", "m")
        self.velocity_limits = tasks.positive_pair(velocity_limits, "velocity_limits", "m/s, rad/s")
        self.heading_weight = check_non_negative(heading_weight, "heading_weight", "m² per unit of 2(1 − cos e_θ)")
        self.effort_weight = check_non_negative(effort_weight, "effort_weight", "per unit |a|²")
        self.failure_penalty = check_non_negative(failure_penalty, "failure_penalty", "reward units")
        # Sensor noise, control delay and domain randomization: see pbc_envs.perturbations.
        self.observation_noise = perturbations.validate_noise_std(observation_noise)
        self.control_delay = perturbations.validate_delay(control_delay)
        self.randomization = perturbations.validate_randomization(randomization)

    def sample_plant(self, rng: np.random.Generator, size: int | None = None) -> tuple[RobotParams, NDArray]:
        """Plant parameters and damping for one episode (``size`` robots): ``params``/``damping`` randomized."""
        return perturbations.sample_plant(rng, self.params, self.damping, self.randomization, size)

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


class DiffDriveEnv(gym.Env):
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
        self.init_position_range = check_non_negative(init_position_range, "init_position_range", "m")
        self.init_heading_range = check_non_negative(init_heading_range, "init_heading_range", "rad")
        self.init_velocity_range = check_non_negative(init_velocity_range, "init_velocity_range", "m/s, rad/s")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, (dynamics.ACTION_DIM,), np.float32)
        low, high = self._observation_bounds()
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self._noise_std = perturbations.broadcast_noise_std(config.observation_noise, low.shape[0])
        self._action_delay = perturbations.ActionDelay(config.control_delay, (dynamics.ACTION_DIM,))
        #: The plant of the current episode (differs from config.params under domain randomization).
        self.plant_params, self.plant_damping = config.params, config.damping
        self.state = np.zeros(dynamics.STATE_DIM)
        self.time = 0.0
        self._steps = 0
        self._renderer = None
        self._path: list[NDArray] = []

    # The parameters a controller may assume, read by ``Policy.for_env``.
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

    # --- what a task defines -------------------------------------------------------------------
    def _observation_bounds(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        raise NotImplementedError

    def _observation(self, state: NDArray, time: float) -> NDArray[np.float32]:
        raise NotImplementedError

    def _target_pose(self, time: float) -> NDArray[np.float64]:
        raise NotImplementedError

    def _sample_initial_state(self) -> NDArray[np.float64]:
        raise NotImplementedError

    def _task_info(self, state: NDArray, time: float) -> dict[str, Any]:
        return {}

    # --- the Gymnasium API ------------------------------------------------------------------------
    def _clipped_observation(self) -> NDArray[np.float32]:
        obs = self._observation(self.state[None], self.time)[0]
        obs = perturbations.add_observation_noise(self.np_random, obs, self._noise_std)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _info(self, **flags: bool) -> dict[str, Any]:
        info = {
            "state": self.state.copy(),
            "time": self.time,
            "energy": float(dynamics.hamiltonian(self.state, self.plant_params)),
            "diverged": False,
            "out_of_arena": False,
            "speed_limit": False,
        }
        info.update(flags)
        info.update(self._task_info(self.state, self.time))
        return info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"state"}
        if unknown:
            raise ValueError(f"reset options may contain only 'state', got unknown keys {sorted(unknown)}")
        self.time = 0.0
        self._steps = 0
        if "state" in options:
            self.state = tasks.validate_state(options["state"], "options['state']", self.config.arena_size)
        else:
            self.state = self._sample_initial_state()
        self.plant_params, self.plant_damping = self.config.sample_plant(self.np_random)
        self._action_delay.reset()
        self._path = [self.state[:2].copy()]
        if self.render_mode == "human":
            self.render()
        return self._clipped_observation(), self._info()

    def step(self, action):
        action = tasks.validate_action(action)
        previous = self.state
        applied = self._action_delay.push(action)
        candidate = self.config.step_physics(previous[None], applied[None], self.plant_params, self.plant_damping)[0]
        diverged, out_of_arena, speed_limit = (
            flag[0]
            for flag in tasks.failure_flags(candidate[None], self.config.arena_size, self.config.velocity_limits)
        )
        self.time = (self._steps + 1) * self.config.dt
        self._steps += 1
        # A diverged state is never shown: the episode ends on the last finite state.
        self.state = previous if diverged else candidate
        target = self._target_pose(self.time)
        reward = float(
            tasks.task_reward(self.state, target, action, self.config.heading_weight, self.config.effort_weight)
        )
        terminated = bool(diverged or out_of_arena or speed_limit)
        if terminated:
            reward -= self.config.failure_penalty
        self._path.append(self.state[:2].copy())
        if self.render_mode == "human":
            self.render()
        info = self._info(diverged=bool(diverged), out_of_arena=bool(out_of_arena), speed_limit=bool(speed_limit))
        return self._clipped_observation(), reward, terminated, False, info

    def _render_reference(self) -> tuple[NDArray | None, NDArray | None]:
        """(reference path points, target pose) drawn under the robot."""
        return None, self._target_pose(self.time)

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
