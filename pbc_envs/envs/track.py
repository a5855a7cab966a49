"""Trajectory tracking of a differential-drive robot (paper Section IV.C, Figs. 5–6)."""

from __future__ import annotations

from typing import Any

from pbc_envs.envs.base import DiffDriveEnv
from pbc_envs.robot_tasks import TrackTask


class DiffDriveTrackEnv(DiffDriveEnv):
    r"""Make a torque-controlled differential-drive robot follow a feasible reference trajectory.

    The reference (default: the paper's circle x_d = cos t, y_d = sin t) has its heading θ_d from the
    nonholonomic constraint (29) (:mod:`pbc_envs.references`), so a perfect tracker exists; the paper's
    PBC is :class:`baselines.PBCTracker`.

    ## Action Space
    ``Box(-1, 1, (2,), float32)`` scaled to ``u = a ⊙ action_limits`` (N, N·m); see
    :class:`~pbc_envs.envs.stabilize.DiffDriveStabilizeEnv`. With the defaults the paper PBC saturates in 0 %
    of the steps of the Figs. 5–6 scenario (largest |u| ≈ 61 N, 27 N·m, in the first seconds).

    ## Observation Space
    ``Box(low, high, (20,), float32)``:

    | Num | Observation | Unit | Bound |
    |-----|-------------|------|-------|
    | 0, 1 | x, y | m | ± ``arena_size`` |
    | 2, 3 | cos θ, sin θ | – | ±1 |
    | 4, 5 | v, ω | m/s, rad/s | ± ``velocity_limits`` |
    | 6, 7 | x_d, y_d (reference position) | m | ± ``arena_size`` |
    | 8, 9 | cos θ_d, sin θ_d | – | ±1 |
    | 10, 11 | v_d, ω_d (reference body velocities) | m/s, rad/s | ± ``velocity_limits`` |
    | 12, 13 | v̇_d, ω̇_d (reference accelerations) | m/s², rad/s² | ± ``velocity_limits / dt`` |
    | 14, 15 | e_x, e_y = R(θ_d)ᵀ(p − p_d): error along / across the reference heading | m | ± 3 ``arena_size`` |
    | 16, 17 | sin e_θ, cos e_θ, e_θ = θ − θ_d | – | ±1 |
    | 18, 19 | v − v_d, ω − ω_d (velocity error) | m/s, rad/s | ± 2 ``velocity_limits`` |

    Columns 0–13 are what the PBC reads; 14–19 restate the error in the frame where it is stationary on the
    circle (in world coordinates v_d changes sign half the time), for learners.

    ## Rewards
    ``r = 1 − tanh(c / b)`` with the step cost ``c = |p − p_d|² + 2 w_θ (1 − cos(θ − θ_d)) + w_u |a|²``, defaults
    w_θ = ``heading_weight`` = 1, w_u = ``effort_weight`` = 0.01, b = ``cost_bound`` = 10: one unit for being
    alive minus the saturated cost, r ≈ 1 − c / b near the reference and 0 < r ≤ 1 always. A terminating
    failure's step earns 0 and the episode ends: it forfeits the ``H − k`` steps left, so failing never earns more
    than surviving and no step is worth more than 1 (:func:`pbc_envs.tasks.forfeit_on_failure`).

    ## Starting State
    Without ``options``: the reference pose q_d(0) plus x, y offsets ~ U(±``init_position_range``) (1 m),
    heading offset ~ U(±``init_heading_range``) (π/4), v, ω ~ U(±``init_velocity_range``) (0).
    ``reset(options={"state": [...]})`` sets the state exactly; the Figs. 5–6 scenario is ``[0, 0, 0, 0, 0]``.

    ## Episode End
    As the stabilization env (``diverged``, ``out_of_arena``, ``speed_limit`` terminate); additionally the
    episode is truncated with ``info["reference_out_of_arena"]`` if the reference leaves the arena.
    Truncated after ``episode_seconds`` (60 s: 1200 steps at the default ``dt``, any ``dt``).

    ## Info
    ``state``, ``time``, ``energy`` as in the stabilization env, plus ``reference`` (q_d, float64 (3,)),
    ``reference_velocity`` (ν_d), ``tracking_error`` (|p − p_d|, m), ``heading_error`` (θ − θ_d wrapped, rad)
    and ``reference_out_of_arena``.

    ## Arguments
    As :class:`~pbc_envs.envs.stabilize.DiffDriveStabilizeEnv` (without ``phase_frequency``), plus
    ``reference``: ``"circle"`` (default), ``"line"`` or a :class:`pbc_envs.references.Reference` instance;
    defaults ``init_position_range=1``, ``init_heading_range=π/4``. Mismatch and noise (``params`` ≠
    ``nominal_params``, ``damping``, ``action_limits``, ``observation_noise``, ``control_delay``, ``randomization``,
    ``traction``, ``actuator``) as there (:mod:`pbc_envs.perturbations`, named scenarios in :mod:`pbc_envs.scenarios`).
    The sensed observation (wheel encoders and an IMU appended after column 19, :mod:`pbc_envs.sensors`) is the
    opt-in wrapper :class:`pbc_envs.wrappers.SensedObservation` (native vector env:
    :class:`~pbc_envs.wrappers.SensedVectorObservation`).

    ## Input checks, subprocess vector envs
    As the stabilization env: every input is checked before anything changes (``TypeError``/``ValueError`` naming
    the argument, ranges in :mod:`pbc_envs.validation`), and a ``SubprocVecEnv``/``AsyncVectorEnv`` worker needs
    ``import pbc_envs`` or the id ``"pbc_envs:pbc_envs/DiffDriveTrack-v2"``. ``reference`` must be a name or a
    :class:`~pbc_envs.references.Reference`.

    ## Example
    >>> import gymnasium as gym, pbc_envs
    >>> from baselines import PBCTracker
    >>> env = gym.make("pbc_envs/DiffDriveTrack-v2")
    >>> obs, info = env.reset(seed=0, options={"state": [0.0, 0.0, 0.0, 0.0, 0.0]})
    >>> policy = PBCTracker.for_env(env)
    >>> action, _ = policy.predict(obs, deterministic=True)
    >>> obs, reward, terminated, truncated, info = env.step(action)

    ## Version History
    * v2, extended: opt-in ``traction`` and ``actuator`` (wheels that slip, motors that lag); without them
      every trajectory is the same as before, bit for bit.
    * v2: reward ``1 − tanh(c / b)`` in [0, 1] per step; a failure forfeits the steps left instead of being
      charged ``b · (H − k)`` in one step. Dynamics, observations, spaces and episode ends are those of v1.
    * v1: bounded reward ``−b tanh(c / b)``; a failure charged ``b`` per remaining step instead of a fixed
      ``failure_penalty`` (removed; leaving the arena paid under v0); truncation at ``episode_seconds`` for any
      ``dt``; observation columns 14–19 (reference-frame and velocity errors).
    * v0: initial release.
    """

    def __init__(self, *, render_mode: str | None = None, **kwargs: Any) -> None:
        # The arguments (table above) are the task's: :class:`pbc_envs.robot_tasks.TrackTask` validates them.
        task = TrackTask(**kwargs)
        super().__init__(task, render_mode)
        self.reference = task.reference
