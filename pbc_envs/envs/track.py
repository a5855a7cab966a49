"""Trajectory tracking of a differential-drive robot (paper Section IV.C, Figs. 5–6)."""

from __future__ import annotations

import numpy as np

from pbc_envs import tasks
from pbc_envs.dynamics import RobotParams
from pbc_envs.envs.base import COST_BOUND, EPISODE_SECONDS, DiffDriveEnv, RobotTaskConfig
from pbc_envs.envs.stabilize import sample_pose_states
from pbc_envs.references import Reference, make_reference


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
    ``r = −b tanh(c / b)`` with the step cost ``c = |p − p_d|² + 2 w_θ (1 − cos(θ − θ_d)) + w_u |a|²``, defaults
    w_θ = ``heading_weight`` = 1, w_u = ``effort_weight`` = 0.01, b = ``cost_bound`` = 10: r ≈ −c near the
    reference and −b ≤ r ≤ 0 always. A terminating failure at step k is charged ``b · (H − k)`` on top, H =
    ``round(episode_seconds / dt)``: every step it did not live is paid at the bound, so failing never earns more
    than surviving (:func:`pbc_envs.tasks.failure_charge`).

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
    ``nominal_params``, ``damping``, ``action_limits``, ``observation_noise``, ``control_delay``, ``randomization``)
    as there (:mod:`pbc_envs.perturbations`, named scenarios in :mod:`pbc_envs.scenarios`).

    ## Input checks, subprocess vector envs
    As the stabilization env: every input is checked before anything changes (``TypeError``/``ValueError`` naming
    the argument, ranges in :mod:`pbc_envs.validation`), and a ``SubprocVecEnv``/``AsyncVectorEnv`` worker needs
    ``import pbc_envs`` or the id ``"pbc_envs:pbc_envs/DiffDriveTrack-v1"``. ``reference`` must be a name or a
    :class:`~pbc_envs.references.Reference`.

    ## Example
    >>> import gymnasium as gym, pbc_envs
    >>> from baselines import PBCTracker
    >>> env = gym.make("pbc_envs/DiffDriveTrack-v1")
    >>> obs, info = env.reset(seed=0, options={"state": [0.0, 0.0, 0.0, 0.0, 0.0]})
    >>> policy = PBCTracker.for_env(env)
    >>> action, _ = policy.predict(obs, deterministic=True)
    >>> obs, reward, terminated, truncated, info = env.step(action)

    ## Version History
    * v1: bounded reward ``−b tanh(c / b)``; a failure charged ``b`` per remaining step instead of a fixed
      ``failure_penalty`` (removed; leaving the arena paid under v0); truncation at ``episode_seconds`` for any
      ``dt``; observation columns 14–19 (reference-frame and velocity errors).
    * v0: initial release.
    """

    def __init__(
        self,
        *,
        dt: float = 0.05,
        substeps: int = 1,
        params: RobotParams | None = None,
        nominal_params: RobotParams | None = None,
        damping=0.0,
        action_limits=(100.0, 50.0),
        arena_size: float = 10.0,
        velocity_limits=(10.0, 10.0),
        reference: str | Reference = "circle",
        init_position_range: float = 1.0,
        init_heading_range: float = np.pi / 4,
        init_velocity_range: float = 0.0,
        heading_weight: float = 1.0,
        effort_weight: float = 0.01,
        cost_bound: float = COST_BOUND,
        episode_seconds: float = EPISODE_SECONDS,
        observation_noise=0.0,
        control_delay: int = 0,
        randomization=None,
        render_mode: str | None = None,
    ) -> None:
        config = RobotTaskConfig(
            dt,
            substeps,
            params,
            nominal_params,
            damping,
            action_limits,
            arena_size,
            velocity_limits,
            heading_weight,
            effort_weight,
            cost_bound,
            observation_noise,
            control_delay,
            randomization,
            episode_seconds,
        )
        self.reference = make_reference(reference, config.nominal_params.d)
        self._grid = ReferenceGrid(self.reference, config.dt, config.arena_size)
        super().__init__(config, init_position_range, init_heading_range, init_velocity_range, render_mode)

    def _observation_bounds(self):
        return tasks.track_observation_bounds(self.config.arena_size, self.config.velocity_limits, self.config.dt)

    def _observe(self, states, steps, low, high):
        pose, velocity, acceleration, _ = self._grid.rows(steps)
        return tasks.observe_track(states, pose, velocity, acceleration, low, high)

    def _targets(self, steps):
        return self._grid.rows(steps)[0]

    def _sample_initial_states(self, rngs):
        return sample_pose_states(
            rngs,
            self._grid.rows(np.zeros(1, dtype=np.int64))[0][0],
            self.init_position_range,
            self.init_heading_range,
            self.init_velocity_range,
        )

    def _task_info(self, states, steps):
        pose, velocity, _, out_of_arena = self._grid.rows(steps)
        return {
            "reference": pose.copy(),  # the grid may hand the same rows out again
            "reference_velocity": velocity.copy(),
            "tracking_error": np.hypot(states[:, 0] - pose[:, 0], states[:, 1] - pose[:, 1]),
            "heading_error": tasks.wrap_angle(states[:, 2] - pose[:, 2]),
            "reference_out_of_arena": out_of_arena,
        }

    def _task_truncated(self, steps):
        return self._grid.rows(steps)[3]

    def _render_reference(self):
        times = np.linspace(max(0.0, self.time - 2 * np.pi), self.time + 2 * np.pi, 200)
        return self.reference(times).pose[:, :2], self._targets(np.array([self._steps]))[0]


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
        self._last_step, self._last_rows = -1, ()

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
            return self._last_rows
        if steps.shape[0] and steps.max() >= self.table.shape[0]:
            self._extend(int(steps.max()))
        block = self.table.take(steps, axis=0)
        return block[:, 0:3], block[:, 3:5], block[:, 5:7], block[:, 7] != 0.0
