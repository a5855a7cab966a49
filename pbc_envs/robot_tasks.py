"""The task layer: one object per robot task, with pure batched methods that every env shell calls.

A task object holds its validated arguments (:class:`RobotTaskConfig`: plant, limits, reward weights,
perturbations) and answers, for N robots at once (states (N, 5), step counts (N,), time = steps · dt):

* :meth:`RobotTask.bounds` — the observation box; :meth:`RobotTask.observe` — noise-free observations;
* :meth:`RobotTask.targets` — the target poses; :meth:`RobotTask.sample_initial` — seeded initial states;
* :meth:`RobotTask.reward`, :meth:`RobotTask.terminal` — the documented formulas
  (:func:`pbc_envs.tasks.task_reward`, :func:`pbc_envs.tasks.failure_flags`);
* :meth:`RobotTask.start` and :meth:`RobotTask.step` — an episode start (state, randomized plant, control delay)
  and one control period through the fused kernel, which evaluates the same reward and failure equations.

The single env (:mod:`pbc_envs.envs`) is a shell with N = 1, the native vector env (:mod:`pbc_envs.vector`) one
with N robots, and the formation env (:mod:`pbc_envs.formation_v0`) runs a leader and followers through the
:class:`StabilizeTask` or :class:`TrackTask` of its mode: same arguments, same perturbations, same equations.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs import _kernels, dynamics, perturbations, tasks, traction, validation
from pbc_envs.actuator import Actuator
from pbc_envs.dynamics import RobotParams
from pbc_envs.references import Reference, make_reference
from pbc_envs.traction import Traction

__all__ = [
    "EPISODE_SECONDS",
    "COST_BOUND",
    "DT",
    "ACTION_LIMITS",
    "ARENA_SIZE",
    "VELOCITY_LIMITS",
    "RobotTaskConfig",
    "ControllerModel",
    "RobotTask",
    "StabilizeTask",
    "TrackTask",
    "ReferenceGrid",
    "sample_pose_states",
]

#: Default episode length in simulated seconds (1200 steps at the default dt = 0.05 s).
EPISODE_SECONDS = 60.0
#: Default saturation b of the per-step cost: the reward is 1 − tanh(c / b) (:func:`pbc_envs.tasks.reward_components`).
COST_BOUND = 10.0
#: Default control period (s).
DT = 0.05
#: Default generalized force and torque at action ±1 (N, N·m).
ACTION_LIMITS = (100.0, 50.0)
#: Default half-width of the square arena (m).
ARENA_SIZE = 10.0
#: Default speed bounds |v| (m/s), |ω| (rad/s).
VELOCITY_LIMITS = (10.0, 10.0)
#: Largest |θ| of a given initial state and largest ``init_heading_range`` (rad).
MAX_HEADING = 1e6


class RobotTaskConfig:
    """Validated arguments common to every robot env (single, vector and formation), all keyword-only.

    Raises ``ValueError`` naming the argument when a value is outside its range and ``TypeError`` when it is not a
    number (a string, a bool, a complex number) or is not an argument at all (a typo). The ranges
    (:mod:`pbc_envs.validation`) are physical: dt in [1e-4, 1] s, substeps in [1, 1000], arena_size in
    [1e-3, 1e6] m, velocity_limits in (0, 1e6], heading/effort weights in [0, 1e6], cost_bound in (0, 1e12],
    episode_seconds in (0, 1e7 dt] (at most 1e7 steps), observation_noise in [0, 1e6], control_delay in [0, 10000]
    (or a pair (k_min, k_max) of such); RobotParams fields as :data:`pbc_envs.dynamics.PARAM_RANGES`, also for
    every randomized plant.
    """

    def __init__(
        self,
        *,
        dt: float = DT,
        substeps: int = 1,
        params: RobotParams | None = None,
        nominal_params: RobotParams | None = None,
        damping: ArrayLike = 0.0,
        action_limits: ArrayLike = ACTION_LIMITS,
        arena_size: float = ARENA_SIZE,
        velocity_limits: ArrayLike = VELOCITY_LIMITS,
        heading_weight: float = 1.0,
        effort_weight: float = 0.01,
        cost_bound: float = COST_BOUND,
        episode_seconds: float = EPISODE_SECONDS,
        observation_noise: ArrayLike = 0.0,
        control_delay: int | tuple[int, int] = 0,
        randomization: Any = None,
        traction: Traction | None = None,
        actuator: Actuator | None = None,
    ) -> None:
        self.dt = validation.check_positive(
            dt, "dt", "s", minimum=validation.DT_RANGE[0], maximum=validation.DT_RANGE[1]
        )
        self.substeps = validation.check_integer(substeps, "substeps", 1, validation.MAX_SUBSTEPS, "RK4 steps per dt")
        self.params = params if params is not None else RobotParams()
        if not isinstance(self.params, RobotParams):
            raise TypeError(f"params must be a pbc_envs.RobotParams, got {type(self.params).__name__}")
        self.nominal_params = nominal_params if nominal_params is not None else self.params
        if not isinstance(self.nominal_params, RobotParams):
            raise TypeError(f"nominal_params must be a pbc_envs.RobotParams, got {type(self.nominal_params).__name__}")
        self.damping = dynamics.validate_damping(damping)
        self.action_limits = np.asarray(validation.positive_pair(action_limits, "action_limits", "N, N·m"))
        low, high = validation.ARENA_SIZE_RANGE
        self.arena_size = validation.check_positive(arena_size, "arena_size", "m", minimum=low, maximum=high)
        self.velocity_limits = validation.positive_pair(
            velocity_limits, "velocity_limits", "m/s, rad/s", maximum=validation.MAX_VELOCITY_LIMIT
        )
        self.heading_weight = validation.check_non_negative(
            heading_weight, "heading_weight", "m² per unit of 2(1 − cos e_θ)", maximum=validation.MAX_REWARD_WEIGHT
        )
        self.effort_weight = validation.check_non_negative(
            effort_weight, "effort_weight", "per unit |a|²", maximum=validation.MAX_REWARD_WEIGHT
        )
        self.cost_bound = validation.check_positive(
            cost_bound, "cost_bound", "reward units per step", maximum=validation.MAX_COST_BOUND
        )
        max_seconds = validation.MAX_EPISODE_STEPS * self.dt
        self.episode_seconds = validation.check_positive(
            episode_seconds,
            "episode_seconds",
            f"s; at most {validation.MAX_EPISODE_STEPS:g} steps of dt = {self.dt:g} s, i.e. {max_seconds:g} s",
            maximum=max_seconds,
        )
        #: Steps of a full episode: the env truncates there (a failure forfeits the steps left to it).
        self.episode_steps = max(1, round(self.episode_seconds / self.dt))
        #: RK4 step length (s).
        self.h = self.dt / self.substeps
        # Sensor noise, control delay and domain randomization: see pbc_envs.perturbations.
        self.observation_noise = perturbations.validate_noise_std(observation_noise)
        self.control_delay = perturbations.validate_delay(control_delay)
        self.randomization = perturbations.validate_randomization(randomization)
        perturbations.check_randomized_plants(self.params, self.damping, self.randomization)
        # Wheels that slip and motors that lag (pbc_envs.traction, pbc_envs.actuator); None is the paper's plant.
        if traction is not None and not isinstance(traction, Traction):
            raise validation.ArgumentTypeError(f"traction must be None or a pbc_envs.Traction, got {traction!r}")
        if actuator is not None and not isinstance(actuator, Actuator):
            raise validation.ArgumentTypeError(f"actuator must be None or a pbc_envs.Actuator, got {actuator!r}")
        self.traction, self.actuator = traction, actuator
        for name, part, owner in (
            ("mu", traction, "traction"),
            ("stiffness", traction, "traction"),
            ("time_constant", actuator, "actuator"),
            ("rate_limit", actuator, "actuator"),
        ):
            if name in self.randomization and part is None:
                raise ValueError(f"randomization[{name!r}] needs {owner}= (a pbc_envs.{owner.capitalize()}), got None")
        #: Whether the plant slips / has motors (then the state carries s / the motors' output, see ``state_dim``).
        self.slip, self.motors = traction is not None, actuator is not None
        self.extended = self.slip or self.motors
        #: Entries of the plant state: ``[x, y, θ, v, ω]``, then the slip ``[s, σ_L, σ_R]`` with traction, then the
        #: motors' output ``[a₁, a₂]`` (action units) with an actuator.
        self.state_dim = dynamics.STATE_DIM + 3 * int(self.slip) + 2 * int(self.motors)
        if traction is not None and not np.all(np.asarray(self.params.J) > 0.0):
            raise ValueError(f"traction needs wheels with spin inertia: params.J must be > 0, got {self.params.J!r}")
        #: RK4 steps per ``h`` of the slipping plant: h · rate ≤ 1 for the stiffest plant randomization can draw.
        self.slip_substeps = self._slip_substeps() if traction is not None else 1
        #: The fused step's coefficient row of the configured plant ``params``/``damping``.
        self.transition_coefficients = self.coefficients_for(self.params, self.damping)

    def initial_ranges(
        self, position_range: Any, heading_range: Any, velocity_range: Any
    ) -> tuple[float, float, float]:
        """Validated ``init_position_range`` (<= 2 arena_size: a start box around a target inside the arena then
        already covers the whole arena), ``init_heading_range`` (<= 1e6 rad) and ``init_velocity_range``
        (<= min(velocity_limits): a random start never violates the speed bound)."""
        position_unit = f"m; at most 2 arena_size = {2.0 * self.arena_size:g}"
        velocity_unit = f"m/s, rad/s; at most min(velocity_limits) = {min(self.velocity_limits):g}"
        check = validation.check_non_negative
        return (
            check(position_range, "init_position_range", position_unit, maximum=2.0 * self.arena_size),
            check(heading_range, "init_heading_range", "rad", maximum=MAX_HEADING),
            check(velocity_range, "init_velocity_range", velocity_unit, maximum=min(self.velocity_limits)),
        )

    def validate_state(self, state: Any, name: str) -> NDArray[np.float64]:
        """A user-given initial state: :func:`pbc_envs.validation.validate_state` against the arena and speed
        bounds."""
        return validation.validate_state(state, name, self.arena_size, self.velocity_limits, MAX_HEADING)

    def _slip_substeps(self) -> int:
        assert self.traction is not None
        ranges = self.randomization
        low = {name: ranges.get(name, (1.0, 1.0))[0] for name in ("m", "I", "J")}
        high = {name: ranges.get(name, (1.0, 1.0))[1] for name in ("d", "stiffness")}
        stiffest = self.params.scaled(**low, d=high["d"])
        rate = traction.slip_rate(stiffest, self.traction) * high["stiffness"]
        steps = max(1, math.ceil(self.h * rate))
        if steps > validation.MAX_SUBSTEPS:
            raise ValueError(
                f"traction: Traction.stiffness = {self.traction.stiffness:g} N·s/m needs {steps} RK4 steps per "
                f"h = {self.h:g} s (at most {validation.MAX_SUBSTEPS}); lower the stiffness or dt"
            )
        return steps

    def sample_plant(self, rng: np.random.Generator, params: RobotParams | None = None) -> tuple[RobotParams, NDArray]:
        """Plant parameters and damping for one robot's episode: ``params`` (default: the configured ``params``)
        and ``damping`` randomized."""
        base = self.params if params is None else params
        return perturbations.sample_plant(rng, base, self.damping, self.randomization)

    def sample_coefficients(
        self, rng: np.random.Generator, params: RobotParams | None = None
    ) -> tuple[tuple[RobotParams, NDArray], NDArray]:
        """One robot's episode plant, ``((params, damping), coefficient row)``: the plant (around ``params``,
        default the configured one), then the traction and motors, randomized in this order
        (:func:`pbc_envs.perturbations.sample_drivetrain`)."""
        params, damping = self.sample_plant(rng, params)
        if not self.extended:
            return (params, damping), self.coefficients_for(params, damping)
        grip, motors = perturbations.sample_drivetrain(rng, self.traction, self.actuator, self.randomization)
        return (params, damping), self.coefficients_for(params, damping, grip, motors)

    def coefficients_for(
        self,
        params: RobotParams,
        damping: NDArray,
        traction: Traction | None = None,
        actuator: Actuator | None = None,
    ) -> NDArray[np.float64]:
        """The fused step's coefficient row for one plant (scalar ``params``, ``damping`` (2,)); with traction or
        motors configured, the drivetrain row (default: the configured ``traction`` and ``actuator``)."""
        row = _kernels.coefficient_row(
            params,
            damping,
            self.action_limits,
            self.arena_size,
            self.velocity_limits,
            self.heading_weight,
            self.effort_weight,
            self.cost_bound,
        )
        if not self.extended:
            return row
        traction = self.traction if traction is None else traction
        actuator = self.actuator if actuator is None else actuator
        return _kernels.drivetrain_row(row, params, traction, actuator, self.dt)

    def plant_terms(self, coefficients: NDArray) -> dict[str, float]:
        """The named entries of one coefficient row (the plant a model-based controller may be told): the action
        limits ``u1_max``, ``u2_max``, the plant ``d``, ``mass_tilde``, ``inertia_tilde``, ``md``, ``b_v``,
        ``b_omega`` and, with traction or motors, ``m``, ``lateral_limit``, ``stiffness``, ``track``,
        ``body_yaw_inertia``, ``wheel_mass``, ``retention``, ``max_change`` (:data:`_kernels.DRIVETRAIN_FIELDS`)."""
        names = _kernels.COEFFICIENT_FIELDS + (_kernels.DRIVETRAIN_FIELDS if self.extended else ())
        row = np.asarray(coefficients, dtype=np.float64)
        return {name: float(row[index]) for index, name in enumerate(names)}

    def pad_states(self, states: NDArray) -> NDArray[np.float64]:
        """States (N, 5) as plant states (N, ``state_dim``): no slip and motors at rest (zeros); wider given."""
        states = np.asarray(states, dtype=np.float64)
        if states.shape[-1] == self.state_dim:
            return states
        padded = np.zeros(states.shape[:-1] + (self.state_dim,))
        padded[..., : dynamics.STATE_DIM] = states[..., : dynamics.STATE_DIM]
        return padded

    def energies(self, states: NDArray, coefficients: NDArray) -> NDArray[np.float64]:
        """The plant energy H of (N, ``state_dim``) states with their coefficient rows."""
        return _kernels.energies(states, coefficients, self.slip)

    def transition(
        self,
        states: NDArray,
        applied_actions: NDArray,
        commanded_actions: NDArray,
        targets: NDArray,
        coefficients: NDArray | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
        """One control period of N robots (default plant: the configured one): ``(new_states, rewards, flags,
        energies)``, flags ``[terminated, diverged, out_of_arena, speed_limit]``; the reward is
        :func:`pbc_envs.tasks.task_reward` at the new state with the commanded action."""
        coefficients = self.transition_coefficients if coefficients is None else coefficients
        if self.extended:
            return _kernels.drivetrain_transition(
                states,
                applied_actions,
                commanded_actions,
                targets,
                coefficients,
                self.h,
                self.substeps,
                self.slip,
                self.motors,
                self.slip_substeps,
            )
        return _kernels.transition(
            states, applied_actions, commanded_actions, targets, coefficients, self.h, self.substeps
        )


class ControllerModel:
    """What a controller built with ``Policy.for_env(env)`` may assume, read from ``config``.

    Shared by the tasks and every env shell (the vector envs forward these names to their task).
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

    @property
    def substeps(self) -> int:
        """RK4 steps per control period (a sampled-data controller predicts with the same integrator)."""
        return self.config.substeps


class RobotTask(ControllerModel):
    """A single-robot task, batched over N robots; subclasses say what is observed and where the target is.

    Args:
        init_position_range, init_heading_range, init_velocity_range: Spread of the random starts (m, rad,
            m/s and rad/s) around the task's initial target pose.
        **config: The keyword arguments of :class:`RobotTaskConfig` (a typo raises ``TypeError``).

    Attributes:
        config: The validated arguments. observation_low, observation_high: the observation box (float32).
        noise_std: Per-entry sensor-noise std (obs_dim,). noisy: whether any std is > 0.
    """

    #: Entries of the task's observation.
    obs_dim: int

    def __init__(
        self, init_position_range: float, init_heading_range: float, init_velocity_range: float, **config: Any
    ) -> None:
        self.config = RobotTaskConfig(**config)
        self.init_position_range, self.init_heading_range, self.init_velocity_range = self.config.initial_ranges(
            init_position_range, init_heading_range, init_velocity_range
        )
        self.observation_low, self.observation_high = self.bounds()
        self.noise_std = perturbations.broadcast_noise_std(self.config.observation_noise, self.obs_dim)
        self.noisy = bool(self.noise_std.any())
        self._unbounded = np.full(self.obs_dim, np.inf, dtype=np.float32)

    # --- what a task defines ---------------------------------------------------------------------------
    def bounds(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``(low, high)`` of the observation (obs_dim,) float32."""
        raise NotImplementedError

    def observe(self, states: NDArray, steps: NDArray, low: NDArray, high: NDArray) -> NDArray[np.float32]:
        """Observations (N, obs_dim) float32 without noise, clipped to ``[low, high]``."""
        raise NotImplementedError

    def targets(self, steps: NDArray) -> NDArray[np.float64]:
        """Target poses (N, 3) at times ``steps · dt``."""
        raise NotImplementedError

    def initial_target(self) -> NDArray[np.float64]:
        """The pose (3,) the random starts are spread around."""
        return self.targets(np.zeros(1, dtype=np.int64))[0]

    def info(self, states: NDArray, steps: NDArray) -> dict[str, NDArray]:
        """Task-specific info entries, each an array with leading axis N."""
        return {}

    def truncated(self, steps: NDArray) -> NDArray[np.bool_] | None:
        """Task-specific truncation at times ``steps · dt`` (N,), or None for never."""
        return None

    def reference_path(self, time: float) -> NDArray[np.float64] | None:
        """Points (K, 2) of the reference around ``time`` for rendering, or None."""
        return None

    # --- the documented formulas -------------------------------------------------------------------------
    def reward(self, states: NDArray, targets: NDArray, actions: NDArray) -> NDArray[np.float64]:
        """The per-step reward ``1 − tanh(c / b)`` (:func:`pbc_envs.tasks.task_reward`) of states against targets."""
        config = self.config
        return tasks.task_reward(
            states, targets, actions, config.heading_weight, config.effort_weight, config.cost_bound
        )

    def terminal(self, states: NDArray) -> NDArray[np.bool_]:
        """Whether each state ends the episode: diverged, out of the arena or beyond a speed bound."""
        diverged, out_of_arena, speed_limit = tasks.failure_flags(
            states, self.config.arena_size, self.config.velocity_limits
        )
        return diverged | out_of_arena | speed_limit

    def sample_initial(self, rngs) -> NDArray[np.float64]:
        """Initial states (N, 5), row i drawn from ``rngs[i]`` around :meth:`initial_target`."""
        return sample_pose_states(
            rngs, self.initial_target(), self.init_position_range, self.init_heading_range, self.init_velocity_range
        )

    # --- episodes ---------------------------------------------------------------------------------------
    def sample_plants(
        self, rngs, params: list[RobotParams] | tuple[RobotParams, ...] | None = None
    ) -> tuple[list[tuple[RobotParams, NDArray]], NDArray[np.float64] | None]:
        """Each robot's plant for the episode, drawn from ``rngs[i]``: ``(plants, coefficients (N, 14))``, or
        the configured plant for all and ``None`` without randomization (nothing drawn).

        ``params`` (one :class:`RobotParams` per robot) replaces the configured ``params`` robot by robot
        (heterogeneous robots): each robot's plant is randomized around its own; without randomization the rows
        are those plants' (nothing drawn)."""
        config = self.config
        if params is not None:
            if len(params) != len(rngs):
                raise ValueError(f"params must give one RobotParams per robot ({len(rngs)}), got {len(params)}")
            if not config.randomization:
                rows = [config.coefficients_for(plant, config.damping) for plant in params]
                return [(plant, config.damping) for plant in params], np.stack(rows)
            drawn = [config.sample_coefficients(rng, plant) for rng, plant in zip(rngs, params, strict=True)]
            return [plant for plant, _ in drawn], np.stack([row for _, row in drawn])
        if not config.randomization:
            return [(config.params, config.damping)] * len(rngs), None
        drawn = [config.sample_coefficients(rng) for rng in rngs]
        return [plant for plant, _ in drawn], np.stack([row for _, row in drawn])

    def sample_delays(self, rngs) -> NDArray[np.int64]:
        """Each robot's control delay for the episode, drawn from ``rngs[i]`` (a fixed delay draws nothing)."""
        return np.array([perturbations.sample_delays(rng, self.config.control_delay) for rng in rngs])

    def start(self, rngs, states: NDArray | None = None):
        """Episode starts of N robots: ``(states (N, 5), plants, coefficients (N, 14) or None, delays (N,))``.

        Draws in this order: every robot's initial state (row i from ``rngs[i]``; none when ``states`` gives them,
        already validated with ``config.validate_state``), then every robot's plant, then every delay; with one
        generator per robot (the single and vector envs) that is state, plant, delay per robot.
        """
        states = self.sample_initial(rngs) if states is None else np.array(states, dtype=np.float64)
        states = self.config.pad_states(states)
        plants, coefficients = self.sample_plants(rngs)
        return states, plants, coefficients, self.sample_delays(rngs)

    def observation(self, states: NDArray, steps: NDArray, rngs) -> NDArray[np.float32]:
        """Observations (N, obs_dim) with sensor noise drawn from ``rngs[i]`` for robot i, then clipped."""
        if not self.noisy:
            return self.observe(states, steps, self.observation_low, self.observation_high)
        return self.perturb(self.observe(states, steps, -self._unbounded, self._unbounded), rngs)

    def perturb(self, raw: NDArray[np.float32], rngs) -> NDArray[np.float32]:
        """Sensor noise on unclipped observations (N, obs_dim), row i from ``rngs[i]``, then the box."""
        noisy = perturbations.add_observation_noise(rngs, raw, self.noise_std)
        return np.clip(noisy, self.observation_low, self.observation_high)

    def step(self, states: NDArray, applied: NDArray, commanded: NDArray, steps: NDArray, coefficients: NDArray):
        """Advance N robots one period; ``steps`` are the step counts *after* the step.

        ``applied`` actions drive the plant, ``commanded`` ones enter the effort term (they differ under a
        control delay). A terminating failure's step earns 0 and the episode ends: it forfeits the rest
        (:func:`pbc_envs.tasks.forfeit_on_failure`).
        Returns ``(new_states, rewards, flags, energies, truncated)``, flags as :meth:`RobotTaskConfig.transition`.
        """
        config = self.config
        new_states, rewards, flags, energies = config.transition(
            states, applied, commanded, self.targets(steps), coefficients
        )
        rewards = tasks.forfeit_on_failure(rewards, flags[:, 0])
        truncated = steps >= config.episode_steps
        by_task = self.truncated(steps)
        return new_states, rewards, flags, energies, truncated if by_task is None else truncated | by_task

    def step_info(self, states: NDArray, steps: NDArray, energies: NDArray, flags: NDArray | None) -> dict:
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
        info.update(self.info(states, steps))
        return info

    # --- one robot: the single env's hot path (the same equations, no N = 1 arrays) ---------------------------
    def step_one(self, state: NDArray, applied: NDArray, commanded: NDArray, step: int, coefficients: NDArray):
        """:meth:`step` for one robot (state (5,), actions (2,), ``step`` the step count after the step).

        Returns ``(new_state (5,), reward, terminated, truncated, flags, energy)`` with Python scalars and
        ``flags = (diverged, out_of_arena, speed_limit)``; equal to row 0 of :meth:`step` (tested).
        """
        config = self.config
        if config.extended:
            new_states, rewards, flags, energies = config.transition(
                state[None], applied[None], commanded[None], self.target_one(step)[None], coefficients
            )
            new_state, reward, energy = new_states[0], float(rewards[0]), float(energies[0])
            terminated, diverged, out_of_arena, speed_limit = (bool(flag) for flag in flags[0])
        else:
            new_state, reward, terminated, diverged, out_of_arena, speed_limit, energy = _kernels.transition_one(
                state, applied, commanded, self.target_one(step), coefficients, config.h, config.substeps
            )
        if terminated:  # a terminating failure's step earns 0 (tasks.forfeit_on_failure)
            reward = 0.0
        truncated = step >= config.episode_steps or self.truncated_one(step)
        return new_state, reward, terminated, truncated, (diverged, out_of_arena, speed_limit), energy

    def observation_one(self, state: NDArray, step: int, rng: np.random.Generator) -> NDArray[np.float32]:
        """:meth:`observation` of one robot, (obs_dim,)."""
        return self.observation(state[None], np.array([step]), (rng,))[0]

    def step_info_one(self, state: NDArray, step: int, energy: float, flags: tuple | None) -> dict[str, Any]:
        """:meth:`step_info` of one robot, with Python scalars (``flags`` None at reset)."""
        diverged, out_of_arena, speed_limit = (False, False, False) if flags is None else flags
        info = {
            "state": state.copy(),
            "time": step * self.config.dt,
            "energy": energy,
            "diverged": diverged,
            "out_of_arena": out_of_arena,
            "speed_limit": speed_limit,
        }
        info.update(self.info_one(state, step))
        return info

    def target_one(self, step: int) -> NDArray[np.float64]:
        """The target pose (3,) at ``step · dt`` (do not write into it)."""
        return self.targets(np.array([step]))[0]

    def truncated_one(self, step: int) -> bool:
        """:meth:`truncated` of one robot."""
        truncated = self.truncated(np.array([step]))
        return False if truncated is None else bool(truncated[0])

    def info_one(self, state: NDArray, step: int) -> dict[str, Any]:
        """:meth:`info` of one robot: each entry without its leading axis (Python scalars for scalar entries)."""
        info = self.info(state[None], np.array([step]))
        return {key: value[0].item() if value.ndim == 1 else value[0].copy() for key, value in info.items()}

    def energies(self, states: NDArray, coefficients: NDArray) -> NDArray[np.float64]:
        """The plant energy H of (N, ``state_dim``) states with their coefficient rows ((14,) or (N, 14); the
        drivetrain rows with traction or motors)."""
        return self.config.energies(states, coefficients)


class StabilizeTask(RobotTask):
    """Drive to the pose (0, 0, 0); the observation carries the time phase (sin wt, cos wt) of the time-periodic
    PBC (:class:`pbc_envs.envs.stabilize.DiffDriveStabilizeEnv` documents it)."""

    obs_dim = tasks.STABILIZE_OBS_DIM

    def __init__(
        self,
        *,
        phase_frequency: float = 1.0,
        init_position_range: float = 2.0,
        init_heading_range: float = math.pi,
        init_velocity_range: float = 0.0,
        **config: Any,
    ) -> None:
        self.phase_frequency = validation.check_positive(
            phase_frequency, "phase_frequency", "rad/s", maximum=validation.MAX_PHASE_FREQUENCY
        )
        super().__init__(init_position_range, init_heading_range, init_velocity_range, **config)

    def bounds(self):
        return tasks.stabilize_observation_bounds(self.config.arena_size, self.config.velocity_limits)

    def observe(self, states, steps, low, high):
        return _kernels.observe_stabilize(states, steps * self.config.dt, self.phase_frequency, low, high)

    def targets(self, steps):
        return np.zeros((steps.shape[0], 3))

    def info(self, states, steps):
        pose_error, heading_error = _kernels.pose_errors(states, self.targets(steps))
        return {"pose_error": pose_error, "heading_error": heading_error}

    #: The target pose of every step (read only).
    _TARGET = np.zeros(3)

    def target_one(self, step):
        return self._TARGET

    def truncated_one(self, step):
        return False

    def info_one(self, state, step):
        x, y, theta = state[:3].tolist()
        return {"pose_error": float(np.hypot(x, y)), "heading_error": tasks.wrap_angle(theta)}

    def observation_one(self, state, step, rng):
        if self.noisy:
            return super().observation_one(state, step, rng)
        times = np.array([step * self.config.dt])
        low, high = self.observation_low, self.observation_high
        return _kernels.observe_stabilize(state[None], times, self.phase_frequency, low, high)[0]


class TrackTask(RobotTask):
    """Follow a feasible reference (default: the paper's circle); the observation carries the reference and the
    error in its frame (:class:`pbc_envs.envs.track.DiffDriveTrackEnv` documents it)."""

    obs_dim = tasks.TRACK_OBS_DIM

    def __init__(
        self,
        *,
        reference: str | Reference = "circle",
        init_position_range: float = 1.0,
        init_heading_range: float = math.pi / 4,
        init_velocity_range: float = 0.0,
        **config: Any,
    ) -> None:
        super().__init__(init_position_range, init_heading_range, init_velocity_range, **config)
        self.reference = make_reference(reference, self.config.nominal_params.d)
        self._grid = ReferenceGrid(self.reference, self.config.dt, self.config.arena_size)

    def bounds(self):
        return tasks.track_observation_bounds(self.config.arena_size, self.config.velocity_limits, self.config.dt)

    def reference_rows(self, steps: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """``(pose (N, 3), velocity (N, 2), acceleration (N, 2), out_of_arena (N,))`` of the reference."""
        return self._grid.rows(steps)

    def observe(self, states, steps, low, high):
        pose, velocity, acceleration, _ = self._grid.rows(steps)
        return self.observe_against(states, pose, velocity, acceleration, low, high)

    @staticmethod
    def observe_against(states, pose, velocity, acceleration, low, high) -> NDArray[np.float32]:
        """The observation of (N, 5) states against given reference rows (the formation's shifted ones)."""
        return _kernels.observe_track(states, pose, velocity, acceleration, low, high)

    def targets(self, steps):
        return self._grid.rows(steps)[0]

    def info(self, states, steps):
        pose, velocity, _, out_of_arena = self._grid.rows(steps)
        tracking_error, heading_error = _kernels.pose_errors(states, pose)
        return {
            "reference": pose.copy(),  # the grid may hand the same rows out again
            "reference_velocity": velocity.copy(),
            "tracking_error": tracking_error,
            "heading_error": heading_error,
            "reference_out_of_arena": out_of_arena,
        }

    def truncated(self, steps):
        return self._grid.rows(steps)[3]

    def target_one(self, step):
        return self._grid.row(step)[0:3]

    def truncated_one(self, step):
        return bool(self._grid.row(step)[7])

    def info_one(self, state, step):
        row = self._grid.row(step)
        (x, y, theta), (x_d, y_d, theta_d) = state[:3].tolist(), row[:3].tolist()
        # pose_error_components on floats, with wrap_angle's float form (the same bits, tested)
        tracking_error, heading_error = np.hypot(x - x_d, y - y_d), tasks.wrap_angle(theta - theta_d)
        return {
            "reference": row[0:3].copy(),
            "reference_velocity": row[3:5].copy(),
            "tracking_error": float(tracking_error),
            "heading_error": heading_error,
            "reference_out_of_arena": bool(row[7]),
        }

    def observation_one(self, state, step, rng):
        if self.noisy:
            return super().observation_one(state, step, rng)
        row = self._grid.row(step)[None]
        low, high = self.observation_low, self.observation_high
        return _kernels.observe_track(state[None], row[:, 0:3], row[:, 3:5], row[:, 5:7], low, high)[0]

    def reference_path(self, time):
        times = np.linspace(max(0.0, time - 2 * np.pi), time + 2 * np.pi, 200)
        return self.reference(times).pose[:, :2]


class ReferenceGrid:
    """The reference sampled at the control instants ``k * dt``, evaluated chunk by chunk and cached.

    The envs only ask for the reference at whole steps, so a per-step scipy dense-output call is replaced by
    an array lookup. Values are the reference's own (``reference(k * dt)`` on a chunk of ``k``).

    Args:
        reference: The reference trajectory.
        dt: Control period (s).
        arena_size: Half-width of the arena (m), for the ``out_of_arena`` column.
        chunk: Number of instants evaluated at a time (default: 2048, and at most ``CHUNK_SECONDS / dt``, so
            that one chunk never asks the reference for more than 400 s of heading integration: a large ``dt``
            does not make the first reset slow; for dt <= 0.195 s the default is 2048).
    """

    #: Longest stretch of simulated time (s) one chunk evaluates (the references' initial integration horizon).
    CHUNK_SECONDS = 400.0

    def __init__(self, reference: Reference, dt: float, arena_size: float, chunk: int | None = None) -> None:
        if chunk is None:
            chunk = max(1, min(2048, int(self.CHUNK_SECONDS // dt)))
        self.reference, self.dt, self.arena_size, self.chunk = reference, dt, arena_size, chunk
        #: One row per instant: ``[x_d, y_d, θ_d, v_d, ω_d, v̇_d, ω̇_d, out_of_arena]`` (the flag as 0/1), so a
        #: lookup is one gather.
        self.table = np.empty((0, 8))
        self._last_step = -1
        self._last_rows: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def pose(self) -> np.ndarray:
        return self.table[:, 0:3]

    @property
    def velocity(self) -> np.ndarray:
        return self.table[:, 3:5]

    @property
    def acceleration(self) -> np.ndarray:
        return self.table[:, 5:7]

    @property
    def out_of_arena(self) -> np.ndarray:
        return self.table[:, 7] != 0.0

    def _extend(self, last_step: int) -> None:
        size = self.table.shape[0]
        new_size = (last_step // self.chunk + 1) * self.chunk
        sample = self.reference(np.arange(size, new_size) * self.dt)
        outside = np.max(np.abs(sample.pose[:, :2]), axis=-1) > self.arena_size
        chunk = np.concatenate([sample.pose, sample.velocity, sample.acceleration, outside[:, None]], axis=1)
        self.table = np.concatenate([self.table, chunk])

    def row(self, step: int) -> np.ndarray:
        """The table row (8,) at one step count (a view of the table: callers must not write into it)."""
        if step >= self.table.shape[0]:
            self._extend(step)
        return self.table[step]

    def rows(self, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(pose (N, 3), velocity (N, 2), acceleration (N, 2), out_of_arena (N,))`` at step counts (N,).

        The first three are views of one (N, 8) gather, fresh for N > 1; for N = 1 the last one is reused while
        the step is the same, so callers must not write into them.
        """
        if steps.shape[0] == 1:  # the single env asks up to four times per step for the same instant
            step = int(steps[0])
            if step != self._last_step:
                if step >= self.table.shape[0]:
                    self._extend(step)
                block = self.table[step : step + 1].copy()
                self._last_rows = block[:, 0:3], block[:, 3:5], block[:, 5:7], block[:, 7] != 0.0
                self._last_step = step
            assert self._last_rows is not None
            return self._last_rows
        if steps.shape[0] and steps.max() >= self.table.shape[0]:
            self._extend(int(steps.max()))
        block = self.table.take(steps, axis=0)
        return block[:, 0:3], block[:, 3:5], block[:, 5:7], block[:, 7] != 0.0


def sample_pose_states(
    rngs, center_pose: ArrayLike, position_range: float, heading_range: float, velocity_range: float
) -> NDArray[np.float64]:
    """States (N, 5) uniformly spread around ``center_pose`` (3,) or per-row centers (N, 3), with uniform body
    velocities: row i draws ``U(−1, 1)⁵`` from ``rngs[i]`` (the same generator may appear several times, drawn in
    row order) scaled by ``(position, position, heading, velocity, velocity)`` ranges."""
    offsets = np.empty((len(rngs), 5))
    for row, rng in enumerate(rngs):
        offsets[row] = rng.uniform(-1.0, 1.0, size=5)
    scales = np.array([position_range, position_range, heading_range, velocity_range, velocity_range])
    centers = np.asarray(center_pose, dtype=np.float64)
    if centers.ndim == 1:
        return np.concatenate([centers, np.zeros(2)]) + offsets * scales
    return np.concatenate([centers, np.zeros((centers.shape[0], 2))], axis=1) + offsets * scales
