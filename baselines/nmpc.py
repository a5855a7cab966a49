r"""Nonlinear model-predictive control (NMPC) of the robot tasks, with CasADi (FATROP or IPOPT).

At every control instant :math:`t_k` the controller solves, over a horizon of N periods,

.. math::

    \min_{a_0,\dots,a_{N-1}}\; \sum_{j=1}^{N} \ell\bigl(z_j, q_d(t_{k+j})\bigr)
        + w_T\,\ell\bigl(z_N, q_d(t_{k+N})\bigr)
        + \sum_{j=0}^{N-1} w_u\,|a_j|^2 + w_\Delta\,|a_j - a_{j-1}|^2

    \text{s.t.}\quad z_0 = \hat z(t_k),\qquad z_{j+1} = \Phi(z_j, a_j),\qquad -1 \le a_j \le 1,

    \ell(z, q_d) = |p - p_d|^2 + w_\theta\, 2\bigl(1 - \cos(\theta - \theta_d)\bigr) + w_\nu\,|\nu - \nu_d|^2,

where Φ is the env's own integrator (:func:`pbc_envs.dynamics.rk4_components`, or
:func:`pbc_envs.traction.slip_rk4_components` with traction: the same functions, evaluated on CasADi symbols,
with the env's substeps) on the controller's **model**, :math:`a_{-1}` the action applied last, p = (x, y), q_d the
target pose (the origin for stabilization, the reference for tracking) and ν_d the reference body velocities. It
applies :math:`a_0` and keeps the plan, shifted by one period, as the next solve's starting point (warm start,
primal and dual).

Two models (``NMPC.for_env(env, model=...)``):

* ``"nominal"`` — what the PBC assumes: the paper's plant with the env's ``nominal_params``, no damping, no slip,
  no motors, and the state read from the observation (x, y, atan2(sin θ, cos θ), v, ω). The competitor.
* ``"plant"`` — the true plant of the episode: its parameters, damping, traction and motors (the env's
  ``plant_coefficients``), and the full state read from the env, slip and motor outputs included (privileged: no
  robot measures its wheel slip). It is the bound of what a controller can reach, not a deployable controller;
  it does not know a control delay or sensor noise.

Two solvers (``NMPC(..., solver=...)``): ``"fatrop"`` (the default), the problem written stage by stage (the
previous action carried as state, so that every cost term and constraint belongs to one stage) for FATROP's
structure-exploiting interior-point method (CasADi's plugin), or ``"ipopt"`` (MUMPS) on the problem as written above:
the same optimum; FATROP's iterations are cheaper and fewer of its solves run out of them where the wheels spin (p99
solve time about half of IPOPT's, under dt = 0.05 on every row of the solve-time benchmark, docs/traction.md).

A solve that fails or runs out of iterations does not raise: the action is the previous plan shifted by the
periods since it was made, or, without one (or once it is used up), the tuned PBC's. :attr:`NMPC.statistics`
counts both and the solve times (median, p99; the real-time factor is dt over the p99 solve time).

Example:
    >>> import gymnasium as gym, pbc_envs
    >>> from baselines.nmpc import NMPC
    >>> env = gym.make("pbc_envs/DiffDriveTrack-v2")
    >>> controller = NMPC.for_env(env, model="nominal", horizon=10)
    >>> observation, _ = env.reset(seed=0)
    >>> action, _ = controller.predict(observation, episode_start=[True])
    >>> action.shape
    (2,)
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs.dynamics import rk4_components
from pbc_envs.traction import slip_rk4_components, wheel_forces

__all__ = [
    "NMPC",
    "NMPCWeights",
    "NMPCStatistics",
    "MODELS",
    "SOLVERS",
    "DEFAULT_SOLVER",
    "PRESETS_FILE",
    "preset_weights",
]

#: The models an NMPC can predict with (see the module docstring).
MODELS = ("nominal", "plant")
#: The NLP solvers an NMPC can use (see :class:`NMPC`): FATROP on the problem written stage by stage (a
#: structure-exploiting interior-point method; the default) or IPOPT on the whole problem (MUMPS).
SOLVERS = ("fatrop", "ipopt")
#: The solver of ``NMPC(...)`` and of the harness's ``nmpc`` / ``nmpc-oracle`` policies.
DEFAULT_SOLVER = "fatrop"
#: The tuned weights and horizon per task, written by ``experiments/tune_nmpc.py`` with how they were found.
PRESETS_FILE = Path(__file__).with_name("nmpc_presets.json")


def preset_weights(task: str, name: str = "tuned") -> dict[str, Any]:
    """``{"weights": NMPCWeights, "horizon": int}`` of preset ``name`` for ``task``: ``"default"`` (the class
    defaults, horizon 20) or ``"tuned"`` (:data:`PRESETS_FILE`)."""
    if name == "default":
        return {"weights": NMPCWeights(), "horizon": 20}
    if name != "tuned":
        raise ValueError(f"weights must be an NMPCWeights, a dict, 'default' or 'tuned', got {name!r}")
    entry = json.loads(PRESETS_FILE.read_text())[task]
    return {"weights": NMPCWeights(**entry["weights"]), "horizon": int(entry["horizon"])}


@dataclass(frozen=True)
class NMPCWeights:
    """Weights of the NMPC cost (see the module docstring).

    Attributes:
        heading: w_θ, per unit of 2(1 − cos e_θ) (m² equivalent), ≥ 0.
        velocity: w_ν, per (m/s)² and (rad/s)² of the reference velocity error (tracking only), ≥ 0.
        effort: w_u, per unit of |a|², ≥ 0.
        smoothness: w_Δ, per unit of |a_j − a_{j−1}|², ≥ 0.
        terminal: w_T, multiplies the stage cost of the last predicted state, ≥ 0.
    """

    heading: float = 0.5
    velocity: float = 0.0
    effort: float = 0.01
    smoothness: float = 0.05
    terminal: float = 5.0

    def __post_init__(self) -> None:
        for item in dataclasses.fields(self):
            value = getattr(self, item.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value)):
                raise TypeError(f"NMPCWeights.{item.name} must be a finite real number, got {value!r}")
            if value < 0.0:
                raise ValueError(f"NMPCWeights.{item.name} must be >= 0, got {value!r}")


@dataclass
class NMPCStatistics:
    """What the solves cost and how often they fell back (accumulated until :meth:`NMPC.reset_statistics`)."""

    solve_seconds: list[float] = field(default_factory=list)
    failed_solves: int = 0
    shifted_fallbacks: int = 0
    pbc_fallbacks: int = 0

    @property
    def solves(self) -> int:
        return len(self.solve_seconds)

    def summary(self, dt: float) -> dict[str, float]:
        """Median and p99 solve time (ms), the real-time factor dt / p99, the failure and fallback counts."""
        seconds = np.asarray(self.solve_seconds) if self.solve_seconds else np.full(1, np.nan)
        p99 = float(np.percentile(seconds, 99))
        return {
            "solves": self.solves,
            "solve_ms_median": 1e3 * float(np.median(seconds)),
            "solve_ms_p99": 1e3 * p99,
            "real_time_factor": dt / p99 if p99 > 0 else math.inf,
            "failed_solves": self.failed_solves,
            "shifted_fallbacks": self.shifted_fallbacks,
            "pbc_fallbacks": self.pbc_fallbacks,
        }


@dataclass
class _Row:
    """One env row's memory between calls."""

    step: int = 0
    last_action: NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))
    warm: dict[str, Any] | None = None
    plan: NDArray[np.float64] | None = None
    plan_age: int = 0


class NMPC:
    """Nonlinear MPC with SB3's ``predict``; build it with :meth:`for_env`.

    Args:
        env: The env it controls (single or native vector env): its task, dt, substeps, action limits, reference
            and, for ``model="plant"``, its true plant and state.
        model: ``"nominal"`` or ``"plant"`` (module docstring).
        horizon: N, control periods predicted (1–200).
        weights: :class:`NMPCWeights`.
        max_iter: The solver's iterations per solve before it counts as failed (falls back).
        fallback: The policy used when no plan is left (default: the tuned PBC of the env).
        compile: Compile the problem's functions to C with the system's C compiler (CasADi's JIT) before the first
            solve: seconds to build, then faster solves (FATROP's about 2× on the slipping model; IPOPT's barely).
        solver: ``"fatrop"`` (the default) or ``"ipopt"``. For FATROP the same problem (the same optimum) is written
            stage by stage, variables ordered [s_0, a_0, s_1, a_1, …, s_N] with s_j = (z_j, a_{j−1}) (the previous
            action carried as state so that the smoothness term and the motors' rate constraints are per stage; with
            motors the model's last two states already are a_{j−1}), z_0 and a_{−1} fixed by bounds; its warm start
            is primal only (FATROP takes no multipliers), IPOPT's primal and dual.
    """

    def __init__(
        self,
        env: Any,
        model: str = "nominal",
        horizon: int = 20,
        weights: NMPCWeights | None = None,
        max_iter: int = 60,
        fallback: Any = None,
        compile: bool = False,
        solver: str = DEFAULT_SOLVER,
    ) -> None:
        import casadi as ca

        if model not in MODELS:
            raise ValueError(f"model must be one of {list(MODELS)}, got {model!r}")
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {list(SOLVERS)}, got {solver!r}")
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or not 1 <= horizon <= 200:
            raise ValueError(f"horizon must be an integer in [1, 200] (control periods), got {horizon!r}")
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or not 1 <= max_iter <= 10_000:
            raise ValueError(f"max_iter must be an integer in [1, 10000], got {max_iter!r}")
        self.weights = weights if weights is not None else NMPCWeights()
        if not isinstance(self.weights, NMPCWeights):
            raise TypeError(f"weights must be an NMPCWeights, got {type(self.weights).__name__}")
        self.env = env
        base = env.unwrapped if hasattr(env, "unwrapped") else env
        self._base = base
        self.config = base.config
        self.model, self.horizon, self.max_iter = model, int(horizon), int(max_iter)
        self.compile = bool(compile)
        self.solver = solver
        self.dt = float(self.config.dt)
        self.tracking = getattr(base, "reference", None) is not None
        self.reference = base.reference if self.tracking else None
        self.observation_dim = int(np.prod(getattr(env, "single_observation_space", env.observation_space).shape))
        oracle = model == "plant"
        self.slip = oracle and self.config.slip
        self.motors = oracle and self.config.motors
        self.state_dim = 5 + 3 * int(self.slip) + 2 * int(self.motors)
        if fallback is None:
            from baselines import pbc_for_env

            fallback = pbc_for_env(env, "tuned")
        self.fallback = fallback
        self.statistics = NMPCStatistics()
        self._rows: dict[int, _Row] = {}
        self._plants: Any = env
        self._reference_table = np.empty((0, 5))
        self._nominal_terms = self._nominal_plant()
        if hasattr(ca.GlobalOptions, "setNumpyMode"):  # numpy functions on CasADi symbols stay symbolic
            ca.GlobalOptions.setNumpyMode(1)
        self._build(ca)

    @classmethod
    def for_env(
        cls,
        env: Any,
        model: str = "nominal",
        horizon: int | None = None,
        weights: NMPCWeights | dict[str, float] | str | None = None,
        **options: Any,
    ) -> NMPC:
        """The NMPC of ``env`` with the given model, horizon and weights: an :class:`NMPCWeights`, a dict of its
        fields, or ``"tuned"`` (the weights and horizon of :data:`PRESETS_FILE`, found by
        ``experiments/tune_nmpc.py``; an explicit ``horizon`` overrides the preset's); ``options``: ``max_iter``,
        ``fallback``, ``compile``, ``solver``. Without weights: :class:`NMPCWeights`'s defaults and a horizon of 20."""
        if isinstance(weights, str):
            task = (
                "track"
                if getattr(env.unwrapped if hasattr(env, "unwrapped") else env, "reference", None) is not None
                else "stabilize"
            )
            preset = preset_weights(task, weights)
            chosen: NMPCWeights | None = preset["weights"]
            horizon = preset["horizon"] if horizon is None else horizon
        elif isinstance(weights, dict):
            chosen = NMPCWeights(**weights)
        else:
            chosen = weights
        return cls(env, model=model, horizon=20 if horizon is None else horizon, weights=chosen, **options)

    # --- the optimal control problem -----------------------------------------------------------------------
    def _nominal_plant(self) -> dict[str, float]:
        params = self._base.nominal_params
        u1_max, u2_max = (float(v) for v in self._base.action_limits)
        return {
            "u1_max": u1_max,
            "u2_max": u2_max,
            "d": params.d,
            "mass_tilde": params.mass_tilde,
            "inertia_tilde": params.inertia_tilde,
            "md": params.m * params.d,
            "b_v": 0.0,
            "b_omega": 0.0,
        }

    #: The solvers' convergence and acceptable tolerances (IPOPT's ``tol`` and ``acceptable_tol``, FATROP's ``tol`` and
    #: ``tol_acceptable``).
    _tolerances = (1e-6, 1e-4)

    #: The coefficient names the model reads, in the order of its parameter vector.
    _PAPER_TERMS = ("u1_max", "u2_max", "d", "mass_tilde", "inertia_tilde", "md", "b_v", "b_omega")
    _SLIP_TERMS = ("m", "lateral_limit", "stiffness", "track", "body_yaw_inertia", "wheel_mass")
    _MOTOR_TERMS = ("retention", "max_change")

    def _terms(self) -> tuple[str, ...]:
        return self._PAPER_TERMS + (self._SLIP_TERMS if self.slip else ()) + (self._MOTOR_TERMS if self.motors else ())

    def _step_function(self, ca: Any) -> Any:
        """Φ(z, a, p): one control period of the model, the env's integrator on CasADi symbols."""
        z = ca.SX.sym("z", self.state_dim)
        a = ca.SX.sym("a", 2)
        names = self._terms()
        p = ca.SX.sym("p", len(names))
        c = {name: p[index] for index, name in enumerate(names)}
        h, substeps = self.config.h, self.config.substeps
        u1, u2 = a[0] * c["u1_max"], a[1] * c["u2_max"]
        if self.slip:
            f_left, f_right = wheel_forces(u1, u2, c["track"])
            slip_substeps = self.config.slip_substeps
            nxt: tuple[Any, ...] = slip_rk4_components(
                z[0],
                z[1],
                z[2],
                z[3],
                z[4],
                z[5],
                z[6],
                z[7],
                f_left,
                f_right,
                c["d"],
                c["m"],
                c["body_yaw_inertia"],
                c["wheel_mass"],
                c["track"],
                c["b_v"],
                c["b_omega"],
                c["lateral_limit"],
                c["stiffness"],
                h / slip_substeps,
                substeps * slip_substeps,
            )
        else:
            nxt = rk4_components(
                z[0],
                z[1],
                z[2],
                z[3],
                z[4],
                u1,
                u2,
                c["d"],
                c["mass_tilde"],
                c["inertia_tilde"],
                c["md"],
                c["b_v"],
                c["b_omega"],
                h,
                substeps,
            )
        if self.motors:  # the motors' output is the applied input (a is the motors' output, see _build)
            nxt = (*nxt, a[0], a[1])
        return ca.Function("step", [z, a, p], [ca.vertcat(*nxt)])

    def _build(self, ca: Any) -> None:
        if self.solver == "fatrop":
            self._build_staged(ca)
            return
        n, horizon, w = self.state_dim, self.horizon, self.weights
        step = self._step_function(ca)
        n_terms = len(self._terms())
        z = ca.SX.sym("z", n, horizon + 1)
        a = ca.SX.sym("a", 2, horizon)
        # parameters: z0, the previous action (motors' output or applied action), references, plant terms
        z0 = ca.SX.sym("z0", n)
        previous = ca.SX.sym("previous", 2)
        reference = ca.SX.sym("reference", 5, horizon)  # x_d, y_d, θ_d, v_d, ω_d at t_{k+1} … t_{k+N}
        terms = ca.SX.sym("terms", n_terms)
        cost = 0
        constraints = [z[:, 0] - z0]
        lower, upper = [np.zeros(n)], [np.zeros(n)]
        last = previous
        for j in range(horizon):
            constraints.append(z[:, j + 1] - step(z[:, j], a[:, j], terms))
            lower.append(np.zeros(n))
            upper.append(np.zeros(n))
            cost = cost + self._stage_cost(ca, z[:, j + 1], reference[:, j], j == horizon - 1)
            cost = cost + w.effort * ca.sumsqr(a[:, j]) + w.smoothness * ca.sumsqr(a[:, j] - last)
            if self.motors:  # a is the motors' output; the command that produces it must lie in [−1, 1]
                retention = terms[n_terms - 2]
                constraints.append((a[:, j] - retention * last) / (1.0 - retention))
                lower.append(-np.ones(2))
                upper.append(np.ones(2))
            last = a[:, j]
        if self.motors:
            # |a_j − a_{j−1}| ≤ ρ dt: bounds that depend on the plant, written as g − ρ dt ≤ 0 and −g − ρ dt ≤ 0
            rate = []
            last = previous
            for j in range(horizon):
                rate += [a[:, j] - last - terms[n_terms - 1], -(a[:, j] - last) - terms[n_terms - 1]]
                last = a[:, j]
            constraints += rate
            lower += [-np.inf * np.ones(2)] * (2 * horizon)
            upper += [np.zeros(2)] * (2 * horizon)
        variables = ca.vertcat(ca.vec(z), ca.vec(a))
        parameters = ca.vertcat(z0, previous, ca.vec(reference), terms)
        problem = {"x": variables, "p": parameters, "f": cost, "g": ca.vertcat(*constraints)}
        options: dict[str, Any] = {
            "print_time": False,
            "error_on_fail": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "max_iter": self.max_iter,
                "tol": self._tolerances[0],
                "acceptable_tol": self._tolerances[1],
                "acceptable_iter": 3,
                "warm_start_init_point": "yes",
                "warm_start_bound_push": 1e-6,
                "warm_start_mult_bound_push": 1e-6,
                "mu_init": 1e-3,
            },
        }
        if self.compile:  # C code of the problem's functions, compiled once (gcc): several times faster solves
            options.update({"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False}})
        self._solver = ca.nlpsol("nmpc", "ipopt", problem, options)
        self._lbg, self._ubg = np.concatenate(lower), np.concatenate(upper)
        bound = np.concatenate([np.full(n * (horizon + 1), -np.inf), np.full(2 * horizon, -1.0)])
        self._lbx, self._ubx = bound, -bound
        self._ubx[: n * (horizon + 1)] = np.inf
        self._n_variables = n * (horizon + 1) + 2 * horizon
        self._state_index = np.arange(n * (horizon + 1)).reshape(horizon + 1, n)
        self._action_index = n * (horizon + 1) + np.arange(2 * horizon).reshape(horizon, 2)
        self._previous_index: NDArray[np.intp] | None = None  # the staged layout's a_{j-1} entries (FATROP's)

    def _stage_cost(self, ca: Any, zj: Any, ref: Any, last_stage: bool) -> Any:
        """ℓ(z_{j+1}, q_d(t_{k+j+1})), times 1 + w_T on the last predicted state (both layouts' stage cost)."""
        w = self.weights
        stage = (zj[0] - ref[0]) ** 2 + (zj[1] - ref[1]) ** 2 + w.heading * 2.0 * (1.0 - ca.cos(zj[2] - ref[2]))
        if self.tracking and w.velocity > 0.0:
            stage = stage + w.velocity * ((zj[3] - ref[3]) ** 2 + (zj[4] - ref[4]) ** 2)
        return stage * (1.0 + (w.terminal if last_stage else 0.0))

    def _build_staged(self, ca: Any) -> None:
        """The problem of :meth:`_build`, stage by stage for FATROP (see the class docstring).

        Stage j ≤ N − 1 has the state s_j = (z_j, a_{j−1}) (without motors; with motors a_{j−1} is z_j's last two
        entries) and the input a_j; its rows of g are the gap s_{j+1} − (Φ(z_j, a_j), a_j) = 0, then (motors) the
        command box and the rate bounds of a_j, which read only s_j and a_j. The cost is a sum of stage terms: the
        effort and smoothness of a_j on stage j, ℓ(z_{j+1}) on stage j + 1. s_0 is fixed by bounds (lbx = ubx)."""
        n, horizon, w = self.state_dim, self.horizon, self.weights
        step = self._step_function(ca)
        n_terms = len(self._terms())
        carried = 0 if self.motors else 2  # the previous action as extra state entries
        m = n + carried
        states = [ca.SX.sym(f"s{j}", m) for j in range(horizon + 1)]
        inputs = [ca.SX.sym(f"a{j}", 2) for j in range(horizon)]
        z0 = ca.SX.sym("z0", n)
        previous = ca.SX.sym("previous", 2)
        reference = ca.SX.sym("reference", 5, horizon)
        terms = ca.SX.sym("terms", n_terms)
        cost = 0
        constraints, lower, upper, path_rows = [], [], [], []
        for j in range(horizon):
            sj, aj = states[j], inputs[j]
            last = sj[n:] if carried else sj[n - 2 :]
            nxt = step(sj[:n], aj, terms)
            constraints.append(states[j + 1] - (ca.vertcat(nxt, aj) if carried else nxt))
            lower.append(np.zeros(m))
            upper.append(np.zeros(m))
            rows = 0
            if self.motors:
                retention, rate = terms[n_terms - 2], terms[n_terms - 1]
                constraints += [(aj - retention * last) / (1.0 - retention), aj - last - rate, -(aj - last) - rate]
                lower += [-np.ones(2), -np.inf * np.ones(2), -np.inf * np.ones(2)]
                upper += [np.ones(2), np.zeros(2), np.zeros(2)]
                rows = 6
            path_rows.append(rows)
            cost = cost + self._stage_cost(ca, states[j + 1][:n], reference[:, j], j == horizon - 1)
            cost = cost + w.effort * ca.sumsqr(aj) + w.smoothness * ca.sumsqr(aj - last)
        path_rows.append(0)
        variables = ca.vertcat(*[item for j in range(horizon) for item in (states[j], inputs[j])], states[horizon])
        parameters = ca.vertcat(z0, previous, ca.vec(reference), terms)
        problem = {"x": variables, "p": parameters, "f": cost, "g": ca.vertcat(*constraints)}
        options: dict[str, Any] = {
            "print_time": False,
            "error_on_fail": False,
            "structure_detection": "manual",
            "N": horizon,
            "nx": [m] * (horizon + 1),
            "nu": [2] * horizon + [0],
            "ng": path_rows,
            "fatrop": {
                "print_level": 0,
                "max_iter": self.max_iter,
                "tol": self._tolerances[0],
                "tol_acceptable": self._tolerances[1],
                "acceptable_iter": 3,
                "mu_init": 1e-3,
                "bound_push": 1e-6,
                "bound_frac": 1e-6,
            },
        }
        if self.compile:
            options.update({"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False}})
        self._solver = ca.nlpsol("nmpc", "fatrop", problem, options)
        self._lbg, self._ubg = np.concatenate(lower), np.concatenate(upper)
        stride = m + 2
        self._n_variables = stride * horizon + m
        offsets = stride * np.arange(horizon + 1)
        self._state_index = offsets[:, None] + np.arange(n)
        self._action_index = offsets[:horizon, None] + m + np.arange(2)
        previous_index = offsets[:, None] + n + np.arange(2)
        self._previous_index = previous_index if carried else None
        # s_0's entries: z_0, then a_{-1} where it is carried (with motors a_{-1} is z_0's last two entries)
        self._initial_index = np.r_[self._state_index[0], previous_index[0]] if carried else self._state_index[0]
        self._lbx = np.full(self._n_variables, -np.inf)
        self._ubx = np.full(self._n_variables, np.inf)
        self._lbx[self._action_index], self._ubx[self._action_index] = -1.0, 1.0

    def _pack(self, states: NDArray, actions: NDArray, previous: NDArray) -> NDArray[np.float64]:
        """The variable vector of states (N + 1, n), actions (N, 2) and a_{−1} (the staged layout carries it)."""
        if self.solver == "ipopt":
            return np.concatenate([states.ravel(), actions.ravel()])
        x = np.empty(self._n_variables)
        x[self._state_index] = states
        x[self._action_index] = actions
        if self._previous_index is not None:
            x[self._previous_index] = np.concatenate([previous[None], actions])
        return x

    # --- the controller -----------------------------------------------------------------------------------
    def reset_statistics(self) -> None:
        self.statistics = NMPCStatistics()

    def _reference_rows(self, step: int) -> NDArray[np.float64]:
        """(5, N) target poses and velocities at t_{step+1} … t_{step+N}."""
        last = step + self.horizon + 1
        if not self.tracking:
            return np.zeros((5, self.horizon))
        if last > self._reference_table.shape[0]:
            size = max(last, 2 * self._reference_table.shape[0], 2048)
            assert self.reference is not None
            sample = self.reference(np.arange(size) * self.dt)
            self._reference_table = np.concatenate([sample.pose, sample.velocity], axis=1)
        return self._reference_table[step + 1 : last].T

    def _estimates(self, observations: NDArray, rows: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Model states (rows, n) and plant terms (rows, k) for this call."""
        if self.model == "nominal":
            states = np.stack(
                [
                    observations[:, 0],
                    observations[:, 1],
                    np.arctan2(observations[:, 3], observations[:, 2]),
                    observations[:, 4],
                    observations[:, 5],
                ],
                axis=1,
            )
            terms = np.tile([self._nominal_terms[name] for name in self._terms()], (rows, 1))
            return states, terms
        true_states, coefficients = self._read_plants()
        if coefficients.shape[0] == 1 and rows > 1:
            coefficients = np.repeat(coefficients, rows, axis=0)
        named = [self.config.plant_terms(row) for row in coefficients]
        terms = np.array([[entry[name] for name in self._terms()] for entry in named])
        return true_states[:, : self.state_dim], terms

    def bind_plants(self, source: Any) -> None:
        """Where ``model="plant"`` reads the true states and plants: a native vector env, a single env, or a list
        of single envs whose rows are the batch rows (the evaluation harness binds its envs)."""
        self._plants = source

    def _read_plants(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        source = self._plants
        if isinstance(source, (list, tuple)):
            envs = [env.unwrapped for env in source]
            return np.stack([env.state for env in envs]), np.stack([env.plant_coefficients for env in envs])
        base = source.unwrapped if hasattr(source, "unwrapped") else source
        states = base.states if hasattr(base, "states") else base.state
        return np.atleast_2d(np.asarray(states, dtype=np.float64)), np.atleast_2d(base.plant_coefficients)

    def _solve(self, row: _Row, z0: NDArray, terms: NDArray, index: int) -> NDArray[np.float64] | None:
        previous = row.last_action
        if self.motors:
            previous = z0[-2:]
        parameters = np.concatenate([z0, previous, self._reference_rows(row.step).ravel(order="F"), terms])
        arguments: dict[str, Any] = {
            "p": parameters,
            "lbx": self._lbx,
            "ubx": self._ubx,
            "lbg": self._lbg,
            "ubg": self._ubg,
        }
        if self.solver == "fatrop":  # s_0 fixed by its bounds
            fixed = self._initial_index
            lbx, ubx = self._lbx.copy(), self._ubx.copy()
            lbx[fixed] = ubx[fixed] = np.concatenate([z0, previous])[: fixed.size]
            arguments["lbx"], arguments["ubx"] = lbx, ubx
        if row.warm is not None:
            arguments.update(row.warm)
        else:
            arguments["x0"] = self._pack(np.tile(z0, (self.horizon + 1, 1)), np.zeros((self.horizon, 2)), previous)
        start = time.perf_counter()
        solution = self._solver(**arguments)
        self.statistics.solve_seconds.append(time.perf_counter() - start)
        stats = self._solver.stats()
        if self.solver == "fatrop":  # FATROP's return flag: 0 converged, 2 at an acceptable point (1: iteration limit)
            stats = {"success": stats.get("fatrop", {}).get("return_flag") in (0, 2)}
        if not stats.get("success", False) or stats.get("return_status") == "Maximum_Iterations_Exceeded":
            self.statistics.failed_solves += 1
            row.warm = None
            return None
        x = np.asarray(solution["x"]).ravel()
        states, actions = x[self._state_index], x[self._action_index]
        # warm start: the plan shifted by one period (last action and state repeated)
        shifted = np.concatenate([states[1:], states[-1:]])
        shifted_actions = np.concatenate([actions[1:], actions[-1:]])
        row.warm = {"x0": self._pack(shifted, shifted_actions, actions[0])}
        if self.solver == "ipopt":
            row.warm["lam_x0"] = np.asarray(solution["lam_x"]).ravel()
            row.warm["lam_g0"] = np.asarray(solution["lam_g"]).ravel()
        return actions

    def _command(self, plan_action: NDArray, previous: NDArray, terms: NDArray) -> NDArray[np.float64]:
        """The action to send for a planned motors' output (the plan is in outputs when the model has motors)."""
        if not self.motors:
            return plan_action
        retention = terms[self._terms().index("retention")]
        return np.clip((plan_action - retention * previous) / (1.0 - retention), -1.0, 1.0)

    def predict(
        self,
        observation: ArrayLike,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Normalized actions (2,) or (N, 2) for one observation or a batch; never raises on a failed solve."""
        observations = np.asarray(observation, dtype=np.float64)
        single = observations.ndim == 1
        if single:
            observations = observations[None]
        if observations.ndim != 2 or observations.shape[1] != self.observation_dim:
            raise ValueError(
                f"NMPC expects observations of shape ({self.observation_dim},) or (N, {self.observation_dim}), "
                f"got shape {np.asarray(observation).shape}"
            )
        rows = observations.shape[0]
        starts = np.ones(rows, dtype=bool) if episode_start is None and not self._rows else None
        if episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool), (rows,))
        states, terms = self._estimates(observations, rows)
        actions = np.empty((rows, 2))
        fallback_rows = []
        for index in range(rows):
            if starts is not None and starts[index] or index not in self._rows:
                self._rows[index] = _Row()
            row = self._rows[index]
            previous = states[index, -2:] if self.motors else row.last_action
            plan = self._solve(row, states[index], terms[index], index)
            if plan is not None:
                row.plan, row.plan_age = plan, 0
                actions[index] = self._command(plan[0], previous, terms[index])
            elif row.plan is not None and row.plan_age + 1 < self.horizon:
                row.plan_age += 1
                self.statistics.shifted_fallbacks += 1
                actions[index] = self._command(row.plan[row.plan_age], previous, terms[index])
            else:
                row.plan = None
                fallback_rows.append(index)
            row.step += 1
        if fallback_rows:
            self.statistics.pbc_fallbacks += len(fallback_rows)
            backup, _ = self.fallback.predict(observations[fallback_rows], deterministic=True)
            actions[fallback_rows] = np.asarray(backup, dtype=np.float64).reshape(len(fallback_rows), 2)
        actions = np.clip(actions, -1.0, 1.0)
        for index in range(rows):
            self._rows[index].last_action = actions[index].copy()
        out = actions.astype(np.float32)
        return (out[0] if single else out), state
