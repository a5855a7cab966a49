"""Pose stabilization of a differential-drive robot (paper Section IV.A, Fig. 2)."""

from __future__ import annotations

from typing import Any

from pbc_envs.envs.base import DiffDriveEnv
from pbc_envs.robot_tasks import StabilizeTask


class DiffDriveStabilizeEnv(DiffDriveEnv):
    r"""Drive a torque-controlled differential-drive robot to the pose (0, 0, 0) and hold it there.

    The plant is the port-Hamiltonian model of the paper's eq. (24) (:mod:`pbc_envs.dynamics`), integrated
    with RK4 under zero-order hold. Nonholonomic: no smooth static feedback stabilizes it (Brockett), so the
    paper's PBC (:class:`baselines.PBCStabilizer`) is time-periodic; the observation carries the time phase.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``, scaled inside the env to ``u = a ⊙ action_limits``:

    | Num | Action | Unit after scaling | Default limit |
    |-----|--------|--------------------|---------------|
    | 0 | generalized force u₁ = (τ_L + τ_R)/r | N | 100 |
    | 1 | generalized torque u₂ = l(τ_R − τ_L)/(2r) | N·m | 50 |

    Out-of-range actions are clipped; NaN/inf or a wrong shape raise ``ValueError``. Wheel torques are
    ``pbc_envs.dynamics.inputs_to_wheel_torques(u, params)``. With the defaults, the paper PBC from the Fig. 2
    start saturates in 0 % of the steps of a 60 s episode (largest |u| ≈ 5.2 N, 0.33 N·m).

    ## Observation Space
    ``Box(low, high, (8,), float32)``:

    | Num | Observation | Unit | Bound |
    |-----|-------------|------|-------|
    | 0 | x | m | ± ``arena_size`` |
    | 1 | y | m | ± ``arena_size`` |
    | 2 | cos θ | – | ±1 |
    | 3 | sin θ | – | ±1 |
    | 4 | v (forward body velocity) | m/s | ± ``velocity_limits[0]`` |
    | 5 | ω (yaw rate) | rad/s | ± ``velocity_limits[1]`` |
    | 6 | sin(w t) | – | ±1 |
    | 7 | cos(w t) | – | ±1 |

    ``w = phase_frequency`` (rad/s), ``t`` the time since reset.

    ## Rewards
    ``r = 1 − tanh(c / b)`` per step with the step cost ``c = x² + y² + 2 w_θ (1 − cos θ) + w_u |a|²``,
    ``w_θ = heading_weight`` (1), ``w_u = effort_weight`` (0.01), ``b = cost_bound`` (10): one unit for being alive
    minus the saturated cost, r ≈ 1 − c / b near the target and 0 < r ≤ 1 always. A terminating failure's step
    earns 0 and the episode ends, so it forfeits the ``H − k`` steps left (H = ``round(episode_seconds / dt)``):
    failing never earns more than surviving, undiscounted or discounted, and no single step is worth more than 1
    (:func:`pbc_envs.tasks.forfeit_on_failure`).

    ## Starting State
    Without ``options``: x, y ~ U(±``init_position_range``) (2 m), θ ~ U(±``init_heading_range``) (π rad),
    v, ω ~ U(±``init_velocity_range``) (0), all from ``self.np_random``. ``reset(options={"state": [x, y, θ, v, ω]})``
    starts from exactly that state (the paper's Fig. 2 scenario here: ``[1, 1, π/4, 0, 0]``).

    ## Episode End
    Terminated when the state is non-finite (``info["diverged"]``, the last finite state is kept), the robot
    leaves the arena ``max(|x|, |y|) > arena_size`` (``info["out_of_arena"]``) or a speed bound is exceeded
    (``info["speed_limit"]``). Truncated after ``episode_seconds`` (60 s: 1200 steps at the default ``dt``; the env
    truncates itself, so this holds for any ``dt``).

    ## Info
    ``state`` (float64 [x, y, θ, v, ω], θ not wrapped), ``time`` (s), ``energy`` (plant H = ½pᵀM⁻¹p, J),
    ``pose_error`` (m, position), ``heading_error`` (rad, wrapped) and the three failure flags. With ``traction``
    the state goes on with the slip ``[s, σ_L, σ_R]`` (m/s: the axle's lateral velocity, each wheel's rim speed
    over the floor) and ``energy`` includes the wheels' spin; with ``actuator`` it ends with the motors' output
    ``[a₁, a₂]`` (action units): ``[x, y, θ, v, ω, s, σ_L, σ_R, a₁, a₂]`` with both.

    ## Arguments
    ``gym.make("pbc_envs/DiffDriveStabilize-v2", **kwargs)``; every argument is keyword-only and an unknown one
    raises ``TypeError``.

    | Argument | Default | Meaning |
    |---|---|---|
    | dt | 0.05 | control period (s) |
    | substeps | 1 | RK4 steps per control period (error vs a 1e-10 solver ≤ 1e-8 over 10 s at dt = 0.05) |
    | params | ``RobotParams()`` | plant parameters (the paper's) |
    | nominal_params | ``params`` | parameters the controllers assume (``for_env`` reads them) |
    | damping | 0 | unmodelled viscous damping diag(R22) (N·s/m, N·m·s/rad) |
    | action_limits | (100, 50) | u at action ±1 (N, N·m) |
    | arena_size | 10 | half-width of the square arena (m) |
    | velocity_limits | (10, 10) | bounds on v (m/s), ω (rad/s) |
    | phase_frequency | 1 | w of the time phase (rad/s) |
    | init_position_range, init_heading_range, init_velocity_range | 2, π, 0 | starting distribution |
    | heading_weight, effort_weight, cost_bound | 1, 0.01, 10 | reward |
    | episode_seconds | 60 | episode length (s); a failure forfeits the steps left to it |
    | observation_noise | 0 | sensor-noise std, scalar or one per observation component |
    | control_delay | 0 | steps between commanding and applying an action, or a range (k_min, k_max) per episode |
    | randomization | None | per-episode multiplicative ranges, e.g. ``{"m": (0.8, 1.2), "damping": (0.5, 1.5)}`` |
    | traction | None | wheels that slip: a :class:`pbc_envs.Traction` (grip μ, slip stiffness) |
    | actuator | None | motors that lag: a :class:`pbc_envs.Actuator` (torque lag T, slew-rate limit) |
    | render_mode | None | ``"rgb_array"`` (headless) or ``"human"`` |

    ``params`` ≠ ``nominal_params``, ``damping``, ``action_limits``, ``observation_noise``, ``control_delay``,
    ``randomization``, ``traction`` and ``actuator`` model what the controllers do not know
    (:mod:`pbc_envs.perturbations`); named combinations are in :mod:`pbc_envs.scenarios`
    (``make_env("stabilize", "combined")``, ``make_env("stabilize", "wet")``). ``traction=None`` and
    ``actuator=None`` are the paper's plant bit for bit; the observation never shows the slip or the motors.
    What a real robot measures of them (wheel encoders, an IMU: :mod:`pbc_envs.sensors`) is an opt-in wrapper,
    :class:`pbc_envs.wrappers.SensedObservation`, that appends ``[e_L, e_R, ω, a_x, a_y]`` after these columns.

    ## Input checks
    Every argument, ``reset`` option and action is checked before anything changes: a wrong type raises
    ``TypeError`` and a bad value ``ValueError``, each naming the argument and the allowed range, and a refused
    ``reset``/``step`` leaves the env exactly as it was. The accepted ranges are physical (constants in
    :mod:`pbc_envs.validation`): dt in [1e-4, 1] s, substeps in [1, 1000], arena_size in [1e-3, 1e6] m,
    velocity_limits ≤ 1e6, ``init_position_range`` ≤ 2 ``arena_size``, ``init_velocity_range`` ≤
    min(``velocity_limits``), a given state inside the arena and the speed bounds, ``RobotParams`` fields in
    :data:`pbc_envs.dynamics.PARAM_RANGES`. The env can be copied and pickled, also after ``render()``.

    ## Subprocess vector envs (SB3 ``SubprocVecEnv``, Gymnasium ``AsyncVectorEnv``)
    The ids are registered by ``import pbc_envs``. A worker started with the ``spawn``/``forkserver`` start method
    is a fresh interpreter that has not imported the package, so either ``import pbc_envs`` in the function that
    builds the env in the worker, or use the module-qualified id, which imports it:
    ``gym.make("pbc_envs:pbc_envs/DiffDriveStabilize-v2")``.

    ## Example
    >>> import gymnasium as gym, pbc_envs
    >>> from baselines import PBCStabilizer
    >>> env = gym.make("pbc_envs/DiffDriveStabilize-v2")
    >>> obs, info = env.reset(seed=0, options={"state": [1.0, 1.0, 0.785398, 0.0, 0.0]})
    >>> policy = PBCStabilizer.for_env(env)
    >>> for _ in range(10):
    ...     action, _ = policy.predict(obs, deterministic=True)
    ...     obs, reward, terminated, truncated, info = env.step(action)
    >>> round(info["time"], 2)
    0.5

    ## Version History
    * v2, extended: opt-in ``traction`` and ``actuator`` (wheels that slip, motors that lag); without them
      every trajectory is the same as before, bit for bit.
    * v2: reward ``1 − tanh(c / b)`` in [0, 1] per step; a failure forfeits the steps left instead of being
      charged ``b · (H − k)`` in one step (up to −11,480 against a per-step bound of −10, which set the scale of
      every normalized RL update). Dynamics, observations, spaces and episode ends are those of v1.
    * v1: bounded reward ``−b tanh(c / b)``; a failure charged ``b`` per remaining step instead of a fixed
      ``failure_penalty`` (removed; driving off paid under v0); truncation at ``episode_seconds`` for any ``dt``.
    * v0: initial release.
    """

    def __init__(self, *, render_mode: str | None = None, **kwargs: Any) -> None:
        # The arguments (table above) are the task's: :class:`pbc_envs.robot_tasks.StabilizeTask` validates them.
        task = StabilizeTask(**kwargs)
        super().__init__(task, render_mode)
        self.phase_frequency = task.phase_frequency
