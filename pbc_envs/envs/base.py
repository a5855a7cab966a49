"""The single-robot env shell: a Gymnasium env over one task object of :mod:`pbc_envs.robot_tasks` (N = 1).

``reset`` seeds ``np_random`` and asks the task for the episode start; ``step`` validates the action, applies
the control delay and calls the task's one-robot step (``RobotTask.step_one``: the compiled equations of its
batched step without N = 1 arrays, tested row for row against it); observations (with sensor noise), rewards,
termination and ``info`` all come from the task, so the native vector env, which calls the task's batched methods
with N robots, cannot differ from it (the formation env shares the task's equations and perturbations; its episode
rules are PettingZoo's, see :mod:`pbc_envs.formation_v0`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from pbc_envs import dynamics, perturbations, validation
from pbc_envs.robot_tasks import ControllerModel, RobotTask


def check_render_mode(render_mode: Any, allowed: list[str]) -> None:
    """Refuse a ``render_mode`` that is not None or one of ``allowed``."""
    if render_mode is not None and (not isinstance(render_mode, str) or render_mode not in allowed):
        raise ValueError(f"render_mode must be None or one of {allowed}, got {render_mode!r}")


class RenderMixin:
    """Lazily created :class:`pbc_envs.rendering.Renderer` of an env with ``render_mode``; ``close`` drops it."""

    render_mode: str | None
    metadata: dict[str, Any]
    _renderer: Any = None

    def _draw(self, extent: float, **frame: Any):
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        from pbc_envs.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, extent=extent, fps=self.metadata["render_fps"])
        return self._renderer.draw(**frame)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class DiffDriveEnv(RenderMixin, ControllerModel, gym.Env):
    """Base class of the single-robot envs; see :class:`DiffDriveStabilizeEnv` and :class:`DiffDriveTrackEnv`.

    Args:
        task: The task (its arguments validated).
        render_mode: ``None``, ``"rgb_array"`` (headless) or ``"human"``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, task: RobotTask, render_mode: str | None) -> None:
        self.task = task
        self.config = task.config
        check_render_mode(render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, (dynamics.ACTION_DIM,), np.float32)
        self.observation_space = gym.spaces.Box(task.observation_low, task.observation_high, dtype=np.float32)
        self._action_delay = perturbations.ActionDelay(self.config.control_delay, (dynamics.ACTION_DIM,))
        #: The plant of the current episode (differs from config.params under domain randomization).
        self.plant_params, self.plant_damping = self.config.params, self.config.damping
        self._coefficients = self.config.transition_coefficients
        self.state = np.zeros(self.config.state_dim)
        self.time = 0.0
        self._steps = 0
        self._path: list[NDArray] = []

    @property
    def plant_coefficients(self) -> NDArray[np.float64]:
        """This episode's plant as a coefficient row (read-only; ``config.plant_terms`` names its entries): what an
        oracle controller that knows the true plant is told."""
        row = np.array(self._coefficients)
        row.flags.writeable = False
        return row

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        # Everything is checked before anything changes (the generator included): a refused reset leaves the env
        # exactly as it was.
        seed = validation.check_seed(seed)
        state = validation.reset_options(options, ("state",)).get("state")
        if state is not None:
            state = self.config.validate_state(state, "options['state']")[None]
        super().reset(seed=seed)
        self.time = 0.0
        self._steps = 0
        rngs = (self.np_random,)
        states, plants, coefficients, delays = self.task.start(rngs, state)
        self.state = states[0]
        self.plant_params, self.plant_damping = plants[0]
        self._coefficients = self.config.transition_coefficients if coefficients is None else coefficients[0]
        self._action_delay.reset()
        self._action_delay.set_delays(delays[0])
        self._path = [self.state[:2].copy()]
        if self.render_mode == "human":
            self.render()
        observation = self.task.observation_one(self.state, 0, self.np_random)
        energy = float(self.task.energies(states, self._coefficients)[0])
        return observation, self.task.step_info_one(self.state, 0, energy, None)

    def step(self, action):
        commanded = validation.validate_action(action)
        applied = self._action_delay.push(commanded)
        step = self._steps + 1
        # the task's one-robot step: the equations of its batched step without N = 1 arrays (the hot path)
        state, reward, terminated, truncated, flags, energy = self.task.step_one(
            self.state, applied, commanded, step, self._coefficients
        )
        self._steps = step
        self.time = step * self.config.dt
        self.state = state
        if self.render_mode is not None:  # the drawn path; render() needs a render_mode
            self._path.append(state[:2].copy())
            if self.render_mode == "human":
                self.render()
        observation = self.task.observation_one(state, step, self.np_random)
        return observation, reward, terminated, truncated, self.task.step_info_one(state, step, energy, flags)

    def render(self):
        return self._draw(
            min(self.config.arena_size, 4.0),
            poses=self.state[None, :3],
            paths=[np.asarray(self._path)],
            targets=self.task.targets(np.array([self._steps])),
            reference_path=self.task.reference_path(self.time),
            time=self.time,
        )
