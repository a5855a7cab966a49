"""The envs' hot path: one fused, numba-compiled step per robot row (private; the equations live elsewhere).

The equations are written once, as element-wise functions on arrays *or* scalars: the plant in
:mod:`pbc_envs.dynamics` (:func:`~pbc_envs.dynamics.rk4_components`), the task's observation, reward and failure
in :mod:`pbc_envs.tasks`. This module compiles row loops that call those same functions with numba (a core
dependency) and otherwise (``PBC_ENVS_NUMBA=0``, or numba missing) calls them on NumPy arrays. Both paths
agree to rounding (tested).

A robot's plant and task constants travel as one float row, ``coefficients[..., FIELD]``, in the layout
:data:`COEFFICIENT_FIELDS`; the field constants below name the columns (numba reads them as compile-time
constants). Only this module and the task layer (:mod:`pbc_envs.robot_tasks`, through :func:`coefficient_row`)
know that layout.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs import tasks
from pbc_envs.actuator import Actuator, actuator_output
from pbc_envs.dynamics import STATE_DIM, RobotParams, kinetic_energy, rk4_components, state_derivative
from pbc_envs.tasks import (
    STABILIZE_OBS_DIM,
    TRACK_OBS_DIM,
    failure_components,
    pose_cost_components,
    pose_error_components,
    reward_components,
    stabilize_features,
    track_features,
    wrap_components,
)
from pbc_envs.traction import (
    Traction,
    body_yaw_inertia,
    ground_speeds,
    rim_speeds,
    slip_energy,
    slip_rk4_components,
    slip_state_derivative,
    wheel_forces,
)

try:  # numba is a core dependency; PBC_ENVS_NUMBA=0 (or an install without it) selects the NumPy path
    if os.environ.get("PBC_ENVS_NUMBA", "1") == "0":
        raise ImportError("disabled by PBC_ENVS_NUMBA=0")
    import numba
    from numba.extending import overload, register_jitable
except ImportError:  # pragma: no cover - exercised with PBC_ENVS_NUMBA=0
    numba = None  # type: ignore[assignment]

#: True when the row kernels are compiled with numba; False means the pure-NumPy path.
NUMBA_ENABLED = numba is not None


def _drop_stale_compilations() -> None:
    """Delete this module's numba cache when the equations it compiles have changed.

    numba's on-disk cache (``cache=True``) is keyed on this file alone, not on the functions of
    :mod:`pbc_envs.dynamics` and :mod:`pbc_envs.tasks` that the kernels call, so an edited equation would keep
    running its old compiled code. A hash of the three sources, stored beside the cache, decides.
    """
    here = Path(__file__)
    sources = tuple(
        here.with_name(name) for name in ("_kernels.py", "dynamics.py", "tasks.py", "traction.py", "actuator.py")
    )
    stamp = hashlib.sha256(b"".join(source.read_bytes() for source in sources)).hexdigest()
    cache = here.parent / "__pycache__"
    marker = cache / "_kernels.equations"
    try:
        if marker.exists() and marker.read_text() == stamp:
            return
        for stale in cache.glob("_kernels.*.nb[ic]"):
            stale.unlink()
        cache.mkdir(exist_ok=True)
        marker.write_text(stamp)
    except OSError:  # a read-only install: numba then compiles in memory or uses its own cache dir
        pass


if NUMBA_ENABLED:
    _drop_stale_compilations()

#: Columns of a coefficient row: action limits (N, N·m), the plant (m, m̃ kg, Ĩ kg·m², m·d kg·m, R22), the task's
#: failure bounds and reward weights.
COEFFICIENT_FIELDS = (
    "u1_max",
    "u2_max",
    "d",
    "mass_tilde",
    "inertia_tilde",
    "md",
    "b_v",
    "b_omega",
    "arena_size",
    "v_max",
    "omega_max",
    "heading_weight",
    "effort_weight",
    "cost_bound",
)
(
    U1_MAX,
    U2_MAX,
    D,
    MASS_TILDE,
    INERTIA_TILDE,
    MD,
    B_V,
    B_OMEGA,
    ARENA_SIZE,
    V_MAX,
    OMEGA_MAX,
    HEADING_WEIGHT,
    EFFORT_WEIGHT,
    COST_BOUND,
) = range(len(COEFFICIENT_FIELDS))

#: Columns appended to a coefficient row when the plant has traction or motors (:func:`drivetrain_row`): the mass
#: m (kg), the axle's grip μN (N), the slip stiffness c (N·s/m), the track l (m), the body's yaw inertia I_b
#: (kg·m²), a wheel's spin inertia J/r² (kg), the motors' retention e^{−dt/T} and largest change per period ρ dt.
DRIVETRAIN_FIELDS = (
    "m",
    "lateral_limit",
    "stiffness",
    "track",
    "body_yaw_inertia",
    "wheel_mass",
    "retention",
    "max_change",
)
(M, LATERAL_LIMIT, STIFFNESS, TRACK, BODY_YAW_INERTIA, WHEEL_MASS, RETENTION, MAX_CHANGE) = range(
    len(COEFFICIENT_FIELDS), len(COEFFICIENT_FIELDS) + len(DRIVETRAIN_FIELDS)
)


def coefficient_row(
    params: RobotParams,
    damping: NDArray[np.float64],
    action_limits: ArrayLike,
    arena_size: float,
    velocity_limits: ArrayLike,
    heading_weight: float,
    effort_weight: float,
    cost_bound: float,
) -> NDArray[np.float64]:
    """One robot's coefficient row (:data:`COEFFICIENT_FIELDS`) for a plant with scalar ``params`` and
    ``damping`` = diag(R22), shape (2,)."""
    action_limits = np.asarray(action_limits, dtype=np.float64)
    velocity_limits = np.asarray(velocity_limits, dtype=np.float64)
    return np.array(
        [
            action_limits[0],
            action_limits[1],
            params.d,
            params.mass_tilde,
            params.inertia_tilde,
            params.m * params.d,
            damping[0],
            damping[1],
            arena_size,
            velocity_limits[0],
            velocity_limits[1],
            heading_weight,
            effort_weight,
            cost_bound,
        ],
        dtype=np.float64,
    )


def drivetrain_row(
    base: NDArray[np.float64],
    params: RobotParams,
    traction: Traction | None,
    actuator: Actuator | None,
    dt: float,
) -> NDArray[np.float64]:
    """A coefficient row ``base`` (:func:`coefficient_row`) extended by :data:`DRIVETRAIN_FIELDS`; the fields of an
    absent part are placeholders its step never reads."""
    lateral = traction.lateral_limit(params.m) if traction is not None else np.inf
    stiffness = traction.stiffness if traction is not None else 0.0
    retention = actuator.retention(dt) if actuator is not None else 0.0
    max_change = actuator.rate_limit * dt if actuator is not None else np.inf
    extra = [
        params.m,
        lateral,
        stiffness,
        params.l,
        body_yaw_inertia(params),
        params.J / params.r**2,
        retention,
        max_change,
    ]
    return np.concatenate([base, np.asarray(extra, dtype=np.float64)])


def energies(states: NDArray[np.float64], coefficients: NDArray[np.float64], slip: bool = False) -> NDArray[np.float64]:
    """The plant energy H of (N, 5) states (or (N, ≥ 8) with ``slip``: :func:`pbc_envs.traction.slip_energy`),
    coefficients (14,) or (N, 14) (drivetrain rows with ``slip``)."""
    if slip:
        c = coefficients
        return slip_energy(
            states[:, 3],
            states[:, 4],
            states[:, 5],
            states[:, 6],
            states[:, 7],
            c[..., M],
            c[..., D],
            c[..., BODY_YAW_INERTIA],
            c[..., WHEEL_MASS],
            c[..., TRACK],
        )
    return kinetic_energy(states[:, 3], states[:, 4], coefficients[..., MASS_TILDE], coefficients[..., INERTIA_TILDE])


def body_accelerations(
    states: NDArray[np.float64], actions: NDArray[np.float64], coefficients: NDArray[np.float64]
) -> NDArray[np.float64]:
    """ν̇ = [v̇, ω̇] of (N, 5) states under normalized actions (N, 2) (clipped to [−1, 1]), coefficients (14,) or
    (N, 14): the plant equation :func:`pbc_envs.dynamics.state_derivative` at these states."""
    c = coefficients if coefficients.ndim == 2 else coefficients[None]
    actions = _clip_unit(actions)
    _, _, _, v_dot, omega_dot = state_derivative(
        states[:, 2],
        states[:, 3],
        states[:, 4],
        actions[:, 0] * c[:, U1_MAX],
        actions[:, 1] * c[:, U2_MAX],
        c[:, D],
        c[:, MASS_TILDE],
        c[:, INERTIA_TILDE],
        c[:, MD],
        c[:, B_V],
        c[:, B_OMEGA],
    )
    return np.stack([v_dot, omega_dot], axis=-1)


def _maybe_njit(function: Callable) -> Callable:
    return numba.njit(cache=True)(function) if NUMBA_ENABLED else function


def select(condition: Any, if_true: Any, if_false: Any) -> Any:
    """Element-wise ``if_true if condition else if_false``: ``np.where`` on arrays, an ``if`` under numba."""
    return np.where(condition, if_true, if_false)


if NUMBA_ENABLED:
    # The element-wise equations become callable from compiled code; they stay plain Python functions otherwise.
    for _function in (
        state_derivative,
        rk4_components,
        kinetic_energy,
        slip_state_derivative,
        slip_rk4_components,
        ground_speeds,
        rim_speeds,
        slip_energy,
        wheel_forces,
        actuator_output,
        stabilize_features,
        track_features,
        pose_cost_components,
        reward_components,
        failure_components,
        wrap_components,
        pose_error_components,
    ):
        register_jitable(_function)

    @overload(select)
    def _select_scalar(condition, if_true, if_false):
        def implementation(condition, if_true, if_false):
            return if_true if condition else if_false

        return implementation


def _clip_unit(value: Any) -> Any:
    return np.minimum(np.maximum(value, -1.0), 1.0)


if NUMBA_ENABLED:
    register_jitable(_clip_unit)


def transition_components(
    x: Any,
    y: Any,
    theta: Any,
    v: Any,
    omega: Any,
    a0: Any,
    a1: Any,
    commanded0: Any,
    commanded1: Any,
    target_x: Any,
    target_y: Any,
    target_theta: Any,
    c: Any,
    h: float,
    substeps: int,
) -> tuple:
    """One control period of a robot task, element-wise: physics, failure flags, reward.

    The applied normalized action ``a`` is clipped to [−1, 1] and scaled by the action limits (the commanded one,
    which differs under a control delay, enters the effort term, also clipped); the plant is integrated with RK4
    (:func:`pbc_envs.dynamics.rk4_components`); a diverged (non-finite) state is replaced by the last finite one;
    the bounded reward (:func:`pbc_envs.tasks.reward_components`) is evaluated at the new state against the
    target pose. ``c`` is the coefficient row (or, on the NumPy path, its columns as rows).

    Returns:
        ``(x, y, θ, v, ω, reward, terminated, diverged, out_of_arena, speed_limit, energy)``.
    """
    a0, a1 = _clip_unit(a0), _clip_unit(a1)
    commanded0, commanded1 = _clip_unit(commanded0), _clip_unit(commanded1)
    nx, ny, ntheta, nv, nomega = rk4_components(
        x,
        y,
        theta,
        v,
        omega,
        a0 * c[U1_MAX],
        a1 * c[U2_MAX],
        c[D],
        c[MASS_TILDE],
        c[INERTIA_TILDE],
        c[MD],
        c[B_V],
        c[B_OMEGA],
        h,
        substeps,
    )
    diverged, out_of_arena, speed_limit = failure_components(
        nx, ny, ntheta, nv, nomega, c[ARENA_SIZE], c[V_MAX], c[OMEGA_MAX]
    )
    # A diverged state is never shown: the episode ends on the last finite state.
    nx = select(diverged, x, nx)
    ny = select(diverged, y, ny)
    ntheta = select(diverged, theta, ntheta)
    nv = select(diverged, v, nv)
    nomega = select(diverged, omega, nomega)
    terminated = diverged | out_of_arena | speed_limit
    reward = reward_components(
        nx,
        ny,
        ntheta,
        target_x,
        target_y,
        target_theta,
        commanded0,
        commanded1,
        c[HEADING_WEIGHT],
        c[EFFORT_WEIGHT],
        c[COST_BOUND],
    )
    energy = kinetic_energy(nv, nomega, c[MASS_TILDE], c[INERTIA_TILDE])
    return nx, ny, ntheta, nv, nomega, reward, terminated, diverged, out_of_arena, speed_limit, energy


if NUMBA_ENABLED:
    register_jitable(transition_components)


def transition(
    states: NDArray[np.float64],
    actions: ArrayLike,
    commanded_actions: ArrayLike,
    targets: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    h: float,
    substeps: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """Batched :func:`transition_components` (the envs' step): one compiled row loop when numba is available.

    Args:
        states: (N, 5) float64. actions: (N, 2) finite normalized actions applied to the plant (clipped here).
        commanded_actions: (N, 2) the actions the agent commanded, for the effort term (= ``actions`` without
            a control delay).
        targets: (N, 3) target poses at the new time.
        coefficients: (14,) or per-robot (N, 14) rows (:func:`coefficient_row`).
        h: RK4 step (s). substeps: RK4 steps per control period.

    Returns:
        ``(new_states (N, 5), rewards (N,), flags (N, 4) bool, energies (N,))`` with flag columns
        ``[terminated, diverged, out_of_arena, speed_limit]`` and energies the plant H at the new states.
    """
    n = states.shape[0]
    if coefficients.ndim == 1:  # one plant for every robot (cheaper than broadcast_to at N = 1)
        coefficients = coefficients[None]
    if NUMBA_ENABLED:
        new_states = np.empty((n, STATE_DIM))
        rewards = np.empty(n)
        flags = np.empty((n, 4), dtype=np.bool_)
        energies_out = np.empty(n)
        _transition_rows(
            states,
            actions,
            commanded_actions,
            targets,
            coefficients,
            h,
            substeps,
            new_states,
            rewards,
            flags,
            energies_out,
        )
        return new_states, rewards, flags, energies_out
    actions = np.asarray(actions, dtype=np.float64)
    commanded_actions = np.asarray(commanded_actions, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        out = transition_components(
            states[:, 0],
            states[:, 1],
            states[:, 2],
            states[:, 3],
            states[:, 4],
            actions[:, 0],
            actions[:, 1],
            commanded_actions[:, 0],
            commanded_actions[:, 1],
            targets[:, 0],
            targets[:, 1],
            targets[:, 2],
            coefficients.T,
            h,
            substeps,
        )
    return np.stack(out[:5], axis=-1), out[5], np.stack(out[6:10], axis=-1), out[10]


@_maybe_njit
def _transition_rows(
    states, actions, commanded, targets, coefficients, h, substeps, new_states, rewards, flags, energies_out
):  # pragma: no cover - compiled
    # One plant for every robot: its coefficient row is taken once (an array view per robot costs reference
    # counting, about as much as the physics).
    shared = coefficients.shape[0] == 1
    plant = coefficients[0]
    for row in range(states.shape[0]):
        if not shared:
            plant = coefficients[row]
        out = transition_components(
            states[row, 0],
            states[row, 1],
            states[row, 2],
            states[row, 3],
            states[row, 4],
            np.float64(actions[row, 0]),
            np.float64(actions[row, 1]),
            np.float64(commanded[row, 0]),
            np.float64(commanded[row, 1]),
            targets[row, 0],
            targets[row, 1],
            targets[row, 2],
            plant,
            h,
            substeps,
        )
        new_states[row, 0] = out[0]
        new_states[row, 1] = out[1]
        new_states[row, 2] = out[2]
        new_states[row, 3] = out[3]
        new_states[row, 4] = out[4]
        rewards[row] = out[5]
        flags[row, 0] = out[6]
        flags[row, 1] = out[7]
        flags[row, 2] = out[8]
        flags[row, 3] = out[9]
        energies_out[row] = out[10]


def transition_one(
    state: NDArray[np.float64],
    action: NDArray[np.float64],
    commanded_action: NDArray[np.float64],
    target: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    h: float,
    substeps: int,
) -> tuple[NDArray[np.float64], float, bool, bool, bool, bool, float]:
    """:func:`transition_components` of one robot (the single env's step, without N = 1 arrays).

    Args: ``state`` (5,), ``action`` and ``commanded_action`` (2,) finite, ``target`` (3,), ``coefficients`` (14,),
    as :func:`transition` for one row.

    Returns:
        ``(new_state (5,), reward, terminated, diverged, out_of_arena, speed_limit, energy)`` as Python scalars,
        equal bit for bit to row 0 of :func:`transition` on the same inputs (tested).
    """
    if NUMBA_ENABLED:
        return _transition_one(state, action, commanded_action, target, coefficients, h, substeps)
    new_states, rewards, flags, energies_out = transition(
        state[None], action[None], commanded_action[None], target[None], coefficients, h, substeps
    )
    terminated, diverged, out_of_arena, speed_limit = (bool(flag) for flag in flags[0])
    return new_states[0], float(rewards[0]), terminated, diverged, out_of_arena, speed_limit, float(energies_out[0])


@_maybe_njit
def _transition_one(state, action, commanded, target, plant, h, substeps):  # pragma: no cover - compiled
    out = transition_components(
        state[0],
        state[1],
        state[2],
        state[3],
        state[4],
        np.float64(action[0]),
        np.float64(action[1]),
        np.float64(commanded[0]),
        np.float64(commanded[1]),
        target[0],
        target[1],
        target[2],
        plant,
        h,
        substeps,
    )
    new_state = np.empty(STATE_DIM)
    new_state[0] = out[0]
    new_state[1] = out[1]
    new_state[2] = out[2]
    new_state[3] = out[3]
    new_state[4] = out[4]
    return new_state, out[5], out[6], out[7], out[8], out[9], out[10]


def drivetrain_components(
    x: Any,
    y: Any,
    theta: Any,
    v: Any,
    omega: Any,
    s: Any,
    sigma_left: Any,
    sigma_right: Any,
    previous0: Any,
    previous1: Any,
    a0: Any,
    a1: Any,
    commanded0: Any,
    commanded1: Any,
    target_x: Any,
    target_y: Any,
    target_theta: Any,
    c: Any,
    h: float,
    substeps: int,
    slip: bool,
    motors: bool,
    slip_substeps: int,
) -> tuple:
    """:func:`transition_components` of a plant with traction (``slip``) and/or motors (``motors``).

    The applied action (clipped) passes the motors (:func:`pbc_envs.actuator.actuator_output` from their previous
    output ``previous``), is scaled by the action limits and drives the slipping plant
    (:func:`pbc_envs.traction.slip_rk4_components`, ``slip_substeps`` RK4 steps per ``h``), or the paper's plant
    without ``slip``. The slip (``s``, ``sigma_*``) and ``previous`` pass through unchanged where their part is off.

    Returns:
        ``(x, y, θ, v, ω, s, σ_L, σ_R, out0, out1, reward, terminated, diverged, out_of_arena, speed_limit,
        energy)``.
    """
    a0, a1 = _clip_unit(a0), _clip_unit(a1)
    commanded0, commanded1 = _clip_unit(commanded0), _clip_unit(commanded1)
    if motors:
        a0 = actuator_output(previous0, a0, c[RETENTION], c[MAX_CHANGE])
        a1 = actuator_output(previous1, a1, c[RETENTION], c[MAX_CHANGE])
    u1, u2 = a0 * c[U1_MAX], a1 * c[U2_MAX]
    if slip:
        f_left, f_right = wheel_forces(u1, u2, c[TRACK])
        nx, ny, ntheta, nv, nomega, ns, nl, nr = slip_rk4_components(
            x,
            y,
            theta,
            v,
            omega,
            s,
            sigma_left,
            sigma_right,
            f_left,
            f_right,
            c[D],
            c[M],
            c[BODY_YAW_INERTIA],
            c[WHEEL_MASS],
            c[TRACK],
            c[B_V],
            c[B_OMEGA],
            c[LATERAL_LIMIT],
            c[STIFFNESS],
            h / slip_substeps,
            substeps * slip_substeps,
        )
    else:
        nx, ny, ntheta, nv, nomega = rk4_components(
            x,
            y,
            theta,
            v,
            omega,
            u1,
            u2,
            c[D],
            c[MASS_TILDE],
            c[INERTIA_TILDE],
            c[MD],
            c[B_V],
            c[B_OMEGA],
            h,
            substeps,
        )
        ns, nl, nr = s, sigma_left, sigma_right
    diverged, out_of_arena, speed_limit = failure_components(
        nx, ny, ntheta, nv, nomega, c[ARENA_SIZE], c[V_MAX], c[OMEGA_MAX]
    )
    bound = tasks.DIVERGENCE_BOUND
    slip_finite = (np.abs(ns) < bound) & (np.abs(nl) < bound) & (np.abs(nr) < bound)
    diverged = diverged | np.logical_not(slip_finite)
    nx = select(diverged, x, nx)
    ny = select(diverged, y, ny)
    ntheta = select(diverged, theta, ntheta)
    nv = select(diverged, v, nv)
    nomega = select(diverged, omega, nomega)
    ns = select(diverged, s, ns)
    nl = select(diverged, sigma_left, nl)
    nr = select(diverged, sigma_right, nr)
    terminated = diverged | out_of_arena | speed_limit
    reward = reward_components(
        nx,
        ny,
        ntheta,
        target_x,
        target_y,
        target_theta,
        commanded0,
        commanded1,
        c[HEADING_WEIGHT],
        c[EFFORT_WEIGHT],
        c[COST_BOUND],
    )
    if slip:
        energy = slip_energy(nv, nomega, ns, nl, nr, c[M], c[D], c[BODY_YAW_INERTIA], c[WHEEL_MASS], c[TRACK])
    else:
        energy = kinetic_energy(nv, nomega, c[MASS_TILDE], c[INERTIA_TILDE])
    return (
        nx,
        ny,
        ntheta,
        nv,
        nomega,
        ns,
        nl,
        nr,
        a0,
        a1,
        reward,
        terminated,
        diverged,
        out_of_arena,
        speed_limit,
        energy,
    )


if NUMBA_ENABLED:
    register_jitable(drivetrain_components)


def drivetrain_transition(
    states: NDArray[np.float64],
    actions: ArrayLike,
    commanded_actions: ArrayLike,
    targets: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    h: float,
    substeps: int,
    slip: bool,
    motors: bool,
    slip_substeps: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """Batched :func:`drivetrain_components`: :func:`transition` for states (N, 5 + 3 slip + 2 motors) laid out
    ``[x, y, θ, v, ω, (s, σ_L, σ_R), (a₁, a₂)]`` and drivetrain coefficient rows (:func:`drivetrain_row`)."""
    n, width = states.shape
    if coefficients.ndim == 1:
        coefficients = coefficients[None]
    slip_column = 5 if slip else -1
    motor_column = 5 + 3 * int(slip) if motors else -1
    if NUMBA_ENABLED:
        new_states = np.empty((n, width))
        rewards = np.empty(n)
        flags = np.empty((n, 4), dtype=np.bool_)
        energies_out = np.empty(n)
        _drivetrain_rows(
            states,
            np.asarray(actions, dtype=np.float64),
            np.asarray(commanded_actions, dtype=np.float64),
            targets,
            coefficients,
            h,
            substeps,
            slip,
            motors,
            slip_substeps,
            slip_column,
            motor_column,
            new_states,
            rewards,
            flags,
            energies_out,
        )
        return new_states, rewards, flags, energies_out
    actions = np.asarray(actions, dtype=np.float64)
    commanded_actions = np.asarray(commanded_actions, dtype=np.float64)
    zeros = np.zeros(n)
    slips = (states[:, 5], states[:, 6], states[:, 7]) if slip else (zeros, zeros, zeros)
    previous0, previous1 = (states[:, motor_column], states[:, motor_column + 1]) if motors else (zeros, zeros)
    with np.errstate(invalid="ignore", over="ignore"):
        out = drivetrain_components(
            states[:, 0],
            states[:, 1],
            states[:, 2],
            states[:, 3],
            states[:, 4],
            slips[0],
            slips[1],
            slips[2],
            previous0,
            previous1,
            actions[:, 0],
            actions[:, 1],
            commanded_actions[:, 0],
            commanded_actions[:, 1],
            targets[:, 0],
            targets[:, 1],
            targets[:, 2],
            coefficients.T,
            h,
            substeps,
            slip,
            motors,
            slip_substeps,
        )
    new_states = np.empty((n, width))
    new_states[:, :5] = np.stack(out[:5], axis=-1)
    if slip:
        new_states[:, 5:8] = np.stack(out[5:8], axis=-1)
    if motors:
        new_states[:, motor_column] = out[8]
        new_states[:, motor_column + 1] = out[9]
    return new_states, out[10], np.stack(out[11:15], axis=-1), out[15]


@_maybe_njit
def _drivetrain_rows(
    states,
    actions,
    commanded,
    targets,
    coefficients,
    h,
    substeps,
    slip,
    motors,
    slip_substeps,
    slip_column,
    motor_column,
    new_states,
    rewards,
    flags,
    energies_out,
):  # pragma: no cover - compiled
    shared = coefficients.shape[0] == 1
    plant = coefficients[0]
    for row in range(states.shape[0]):
        if not shared:
            plant = coefficients[row]
        s = states[row, slip_column] if slip else 0.0
        sigma_left = states[row, slip_column + 1] if slip else 0.0
        sigma_right = states[row, slip_column + 2] if slip else 0.0
        previous0 = states[row, motor_column] if motors else 0.0
        previous1 = states[row, motor_column + 1] if motors else 0.0
        out = drivetrain_components(
            states[row, 0],
            states[row, 1],
            states[row, 2],
            states[row, 3],
            states[row, 4],
            s,
            sigma_left,
            sigma_right,
            previous0,
            previous1,
            actions[row, 0],
            actions[row, 1],
            commanded[row, 0],
            commanded[row, 1],
            targets[row, 0],
            targets[row, 1],
            targets[row, 2],
            plant,
            h,
            substeps,
            slip,
            motors,
            slip_substeps,
        )
        new_states[row, 0] = out[0]
        new_states[row, 1] = out[1]
        new_states[row, 2] = out[2]
        new_states[row, 3] = out[3]
        new_states[row, 4] = out[4]
        if slip:
            new_states[row, slip_column] = out[5]
            new_states[row, slip_column + 1] = out[6]
            new_states[row, slip_column + 2] = out[7]
        if motors:
            new_states[row, motor_column] = out[8]
            new_states[row, motor_column + 1] = out[9]
        rewards[row] = out[10]
        flags[row, 0] = out[11]
        flags[row, 1] = out[12]
        flags[row, 2] = out[13]
        flags[row, 3] = out[14]
        energies_out[row] = out[15]


def pose_errors(states: NDArray[np.float64], targets: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """:func:`pbc_envs.tasks.pose_error_components` of (N, 5) states against (N, 3) target poses (the envs' info
    entries): one compiled pass when numba is available, NumPy's values either way (tested)."""
    if NUMBA_ENABLED:
        distance, heading = np.empty(states.shape[0]), np.empty(states.shape[0])
        _pose_error_rows(states, targets, distance, heading)
        return distance, heading
    return pose_error_components(*states[:, :3].T, *targets.T)


@_maybe_njit
def _pose_error_rows(states, targets, distance, heading):  # pragma: no cover - compiled
    for row in range(states.shape[0]):
        distance[row], heading[row] = pose_error_components(
            states[row, 0], states[row, 1], states[row, 2], targets[row, 0], targets[row, 1], targets[row, 2]
        )


def observe_stabilize(
    states: NDArray[np.float64], times: NDArray[np.float64], phase_frequency: float, low: NDArray, high: NDArray
) -> NDArray[np.float32]:
    """:func:`pbc_envs.tasks.stabilize_observation` of (N, 5) states at times (N,), clipped to ``[low, high]``."""
    if NUMBA_ENABLED:
        out = np.empty((states.shape[0], STABILIZE_OBS_DIM), dtype=np.float32)
        _stabilize_observation_rows(states, times, phase_frequency, low, high, out)
        return out
    return np.clip(tasks.stabilize_observation(states, times, phase_frequency), low, high)


def observe_track(
    states: NDArray[np.float64],
    reference_pose: NDArray[np.float64],
    reference_velocity: NDArray[np.float64],
    reference_acceleration: NDArray[np.float64],
    low: NDArray,
    high: NDArray,
) -> NDArray[np.float32]:
    """:func:`pbc_envs.tasks.track_observation` of (N, 5) states against (N, ·) reference rows, clipped."""
    if NUMBA_ENABLED:
        out = np.empty((states.shape[0], TRACK_OBS_DIM), dtype=np.float32)
        _track_observation_rows(states, reference_pose, reference_velocity, reference_acceleration, low, high, out)
        return out
    observation = tasks.track_observation(states, reference_pose, reference_velocity, reference_acceleration)
    return np.clip(observation, low, high)


@_maybe_njit
def _stabilize_observation_rows(states, times, phase_frequency, low, high, out):  # pragma: no cover - compiled
    for row in range(states.shape[0]):
        features = stabilize_features(
            states[row, 0], states[row, 1], states[row, 2], states[row, 3], states[row, 4], phase_frequency * times[row]
        )
        for column in range(STABILIZE_OBS_DIM):
            out[row, column] = min(max(np.float32(features[column]), low[column]), high[column])


@_maybe_njit
def _track_observation_rows(states, pose, velocity, acceleration, low, high, out):  # pragma: no cover - compiled
    for row in range(states.shape[0]):
        features = track_features(
            states[row, 0],
            states[row, 1],
            states[row, 2],
            states[row, 3],
            states[row, 4],
            pose[row, 0],
            pose[row, 1],
            pose[row, 2],
            velocity[row, 0],
            velocity[row, 1],
            acceleration[row, 0],
            acceleration[row, 1],
        )
        for column in range(TRACK_OBS_DIM):
            out[row, column] = min(max(np.float32(features[column]), low[column]), high[column])
