r"""A control-barrier-function safety filter on any policy's actions (the Robotarium's route; Wang, Ames &
Egerstedt, "Safety barrier certificates for collisions-free multirobot systems", IEEE T-RO 2017).

Each robot is a disc of radius :math:`\rho_i` around its mass centre :math:`p_i = (x_i, y_i)` (the state's first two
entries). For the plant of :mod:`pbc_envs.dynamics` (nominal model, no damping),

.. math::

    \dot p_i = R(\theta_i)\begin{bmatrix} v_i \\ d\,\omega_i \end{bmatrix}, \qquad
    \ddot p_i = \underbrace{R(\theta_i)\begin{bmatrix} \dot v_i^0 - d\,\omega_i^2 \\
        d\,\dot\omega_i^0 + v_i\,\omega_i \end{bmatrix}}_{c_i}
      + \underbrace{R(\theta_i)\operatorname{diag}\!\Bigl(\frac{\bar u_1}{\tilde m},
        \frac{d\,\bar u_2}{\tilde I}\Bigr)}_{G_i} a_i,

with :math:`(\dot v^0, \dot\omega^0) = M^{-1}J_{22}(p)\nu` the input-free acceleration, :math:`a_i \in [-1, 1]^2`
the normalized action and :math:`\bar u` the action limits. :math:`G_i` is invertible because the mass centre lies
:math:`d > 0` ahead of the axle, so the mass centre needs no look-ahead point. For a pair (or a robot and a static
obstacle disc at :math:`o` of radius :math:`\rho_o`, with :math:`\ddot o = 0`) the barrier

.. math::

    h_{ij} = \lVert p_i - p_j \rVert^2 - D_{ij}^2, \qquad D_{ij} = \rho_i + \rho_j + \delta,

has relative degree 2 in the actions; the exponential CBF condition (Nguyen & Sreenath 2016)
:math:`\ddot h + k_1 \dot h + k_0 h \ge 0` with :math:`\dot h = 2\Delta p^\top \Delta\dot p` and
:math:`\ddot h = 2\lVert\Delta\dot p\rVert^2 + 2\Delta p^\top(\Delta c + G_i a_i - G_j a_j)` is affine in the actions.
The filter solves, at every step, the quadratic program

.. math::

    \min_{a,\ s \ge 0}\ \sum_i \lVert a_i - \hat a_i \rVert^2 + w \sum_k s_k^2 \quad \text{s.t.}\quad
    \ddot h_k + k_1 \dot h_k + k_0 h_k + s_k \ge 0, \quad -1 \le a \le 1,

over the controlled robots' actions (:math:`\hat a` the policy's; a robot that is not controlled, e.g. a scripted
leader, keeps the action it is given, zero if unknown, and the other robot of its pair takes the whole constraint).
The slacks keep the QP feasible where the box cannot satisfy every barrier; the largest slack of a step is
:attr:`SafetyFilter.last_slack`. With :math:`k_0 = k_1^2/4` the roots of :math:`s^2 + k_1 s + k_0` are real, so
from :math:`h(0) > 0` and :math:`\dot h(0) + (k_1/2) h(0) \ge 0` the continuous-time closed loop keeps :math:`h > 0`
(tested along ``solve_ivp``); in the env the input is held for a control period, which :math:`\delta` covers.

The QP is solved by OSQP (``pip install 'pbc-envs[safety]'``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs.dynamics import RobotParams, vector_field

__all__ = ["SafetyGains", "SafetyFilter", "FilteredFormation", "pair_barriers"]


@dataclass(frozen=True)
class SafetyGains:
    """Gains of the exponential CBF condition and the QP.

    Attributes:
        k1: Damping of the barrier's second-order condition (1/s), > 0.
        k0: Its stiffness (1/s²), > 0; ``k1² / 4`` (the default) gives real roots.
        margin: δ, added to the sum of the radii (m), ≥ 0: covers the held input of a control period.
        slack_weight: w, the QP's price of violating a barrier condition, > 0.
    """

    k1: float = 4.0
    k0: float = 4.0
    margin: float = 0.1
    slack_weight: float = 1e6

    def __post_init__(self) -> None:
        for name in ("k1", "k0", "slack_weight"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise ValueError(f"SafetyGains.{name} must be a finite number > 0, got {value!r}")
        if not (isinstance(self.margin, int | float) and np.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"SafetyGains.margin must be a finite number >= 0 (m), got {self.margin!r}")


def _rotation(theta: NDArray) -> NDArray:
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _kinematics(states: NDArray, params: RobotParams, limits: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Per robot: the mass centre's velocity ṗ (n, 2), its input-free acceleration c (n, 2) and G (n, 2, 2)."""
    theta, v, omega = states[:, 2], states[:, 3], states[:, 4]
    rotation = _rotation(theta)
    d = np.broadcast_to(np.asarray(params.d, dtype=np.float64), theta.shape)
    velocity = np.einsum("nij,nj->ni", rotation, np.stack([v, d * omega], -1))
    free = vector_field(states, np.zeros((len(states), 2)), params)[:, 3:5]  # M⁻¹ J22(p) ν
    drift = np.einsum("nij,nj->ni", rotation, np.stack([free[:, 0] - d * omega**2, d * free[:, 1] + v * omega], -1))
    scale = np.stack([limits[0] / np.broadcast_to(params.mass_tilde, theta.shape),
                      d * limits[1] / np.broadcast_to(params.inertia_tilde, theta.shape)], -1)  # fmt: skip
    return velocity, drift, rotation * scale[:, None, :]


def pair_barriers(states: ArrayLike, radii: ArrayLike, obstacles: ArrayLike = (), margin: float = 0.0) -> NDArray:
    """Every barrier value h: the pairs i < j first (row-major), then each robot against each obstacle."""
    states = np.asarray(states, dtype=np.float64)
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(states),))
    i, j = np.triu_indices(len(states), 1)
    delta = states[i, :2] - states[j, :2]
    values = [np.sum(delta**2, -1) - (radii[i] + radii[j] + margin) ** 2]
    discs = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    if len(discs):
        gap = states[:, None, :2] - discs[None, :, :2]
        values.append((np.sum(gap**2, -1) - (radii[:, None] + discs[None, :, 2] + margin) ** 2).ravel())
    return np.concatenate(values)


class SafetyFilter:
    """The CBF-QP filter of the module docstring for ``n`` robots of one plant model.

    Args:
        radii: Each robot's disc radius ρ_i (m), one number or one per robot.
        obstacles: Static discs ``(x, y, radius)`` (m), shape (k, 3).
        params: The model the barrier conditions use (the controllers' nominal model).
        action_limits: ū = (N, N·m) of a normalized action.
        gains: :class:`SafetyGains`.

    ``filter(states, actions, controlled)`` returns the safe actions; :attr:`last_slack` is the largest slack of the
    last QP (0 when every barrier condition held) and :attr:`last_active` whether the filter changed an action.
    """

    def __init__(
        self,
        radii: ArrayLike,
        obstacles: ArrayLike = (),
        params: RobotParams | None = None,
        action_limits: ArrayLike = (100.0, 50.0),
        gains: SafetyGains | None = None,
    ) -> None:
        self.radii = np.asarray(radii, dtype=np.float64)
        if not np.all(np.isfinite(self.radii)) or np.any(self.radii <= 0):
            raise ValueError(f"radii must be finite and > 0 (m), got {self.radii.tolist()!r}")
        self.obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(self.obstacles)) or np.any(self.obstacles[:, 2] <= 0):
            raise ValueError(f"obstacles must be finite (x, y, radius) rows with radius > 0, got {obstacles!r}")
        self.params = params if params is not None else RobotParams()
        self.action_limits = np.asarray(action_limits, dtype=np.float64)
        if self.action_limits.shape != (2,) or np.any(self.action_limits <= 0):
            raise ValueError(f"action_limits must be two numbers > 0 (N, N·m), got {action_limits!r}")
        self.gains = gains if gains is not None else SafetyGains()
        self.last_slack = 0.0
        self.last_active = False

    def constraints(self, states: ArrayLike) -> tuple[NDArray, NDArray]:
        """``(A, b)`` of the barrier conditions ``A a ≥ b`` on the stacked actions ``a`` (2 per robot)."""
        states = np.asarray(states, dtype=np.float64)
        n = len(states)
        radii = np.broadcast_to(self.radii, (n,))
        velocity, drift, gain = _kinematics(states, self.params, self.action_limits)
        k0, k1, margin = self.gains.k0, self.gains.k1, self.gains.margin
        rows, bounds = [], []
        i, j = np.triu_indices(n, 1)
        # (robot, the other robot or None for an obstacle, the other's position, velocity, acceleration, radius)
        pairs: list[tuple[int, int | None, NDArray, NDArray, NDArray, float]] = [
            (int(a), int(b), states[b, :2], velocity[b], drift[b], float(radii[b])) for a, b in zip(i, j, strict=True)
        ]
        pairs += [(a, None, o[:2], np.zeros(2), np.zeros(2), float(o[2])) for a in range(n) for o in self.obstacles]
        for a, b, position, speed, acceleration, radius in pairs:
            delta, rate = states[a, :2] - position, velocity[a] - speed
            h = delta @ delta - (radii[a] + radius + margin) ** 2
            row = np.zeros(2 * n)
            row[2 * a : 2 * a + 2] = 2.0 * delta @ gain[a]
            if b is not None:
                row[2 * b : 2 * b + 2] = -2.0 * delta @ gain[b]
            # ḧ + k1 ḣ + k0 h ≥ 0 with the inputs moved to the left
            free = 2.0 * rate @ rate + 2.0 * delta @ (drift[a] - acceleration) + k1 * 2.0 * delta @ rate + k0 * h
            rows.append(row)
            bounds.append(-free)
        return np.array(rows).reshape(-1, 2 * n), np.array(bounds)

    def filter(self, states: ArrayLike, actions: ArrayLike, controlled: ArrayLike | None = None) -> NDArray:
        """The actions closest to ``actions`` (n, 2) that satisfy every barrier condition (softened by slacks)."""
        import osqp
        from scipy import sparse

        nominal = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        n = len(nominal)
        mask = np.ones(n, bool) if controlled is None else np.asarray(controlled, bool)
        A, b = self.constraints(states)
        if len(A) == 0 or np.all(A @ nominal.ravel() >= b):
            self.last_slack, self.last_active = 0.0, False
            return nominal
        k = len(A)
        # variables x = [a (2n), s (k)]: minimize ½xᵀPx + qᵀx = |a − â|² + w|s|² (+ const), subject to
        # b ≤ A a + s, the box on a (robots not controlled fixed at their action) and s ≥ 0
        P = sparse.diags(np.concatenate([np.full(2 * n, 2.0), np.full(k, 2.0 * self.gains.slack_weight)]), format="csc")
        q = np.concatenate([-2.0 * nominal.ravel(), np.zeros(k)])
        rows = sparse.vstack([sparse.hstack([A, sparse.eye(k)]), sparse.eye(2 * n + k)], format="csc")
        fixed = np.repeat(~mask, 2)
        low = np.concatenate([b, np.where(fixed, nominal.ravel(), -1.0), np.zeros(k)])
        high = np.concatenate([np.full(k, np.inf), np.where(fixed, nominal.ravel(), 1.0), np.full(k, np.inf)])
        solver = osqp.OSQP()
        solver.setup(P, q, rows, low, high, eps_abs=1e-9, eps_rel=1e-9, max_iter=20000, polishing=True, verbose=False)
        result = solver.solve(raise_error=False)
        if result.x is None or not np.all(np.isfinite(result.x)):  # no solution: the policy's action, flagged
            self.last_slack, self.last_active = float("inf"), False
            return nominal
        safe = np.clip(result.x[: 2 * n].reshape(n, 2), -1.0, 1.0)
        self.last_slack = float(np.max(result.x[2 * n :], initial=0.0))
        self.last_active = True
        return safe

    @classmethod
    def for_env(cls, env: Any, policy: Any, gains: SafetyGains | None = None) -> FilteredFormation:
        """``policy`` (anything with ``act(observations) -> {agent: action}``, e.g. :class:`baselines.PBCFormation`)
        behind the filter on a :mod:`pbc_envs.formation_v1` env: the env's bodies and obstacles, the controllers'
        nominal model and action limits; the followers are filtered, the leader keeps its action (it does not
        react to its followers)."""
        for attribute in ("robot_radii", "obstacle_array", "states"):
            if not hasattr(env, attribute):
                raise TypeError(f"SafetyFilter.for_env needs a formation_v1 env (with {attribute!r}), got {env!r}")
        safety = cls(env.robot_radii, env.obstacle_array, env.nominal_params, env.action_limits, gains)
        return FilteredFormation(env, policy, safety)


class FilteredFormation:
    """A formation policy whose followers' actions pass :class:`SafetyFilter` (centralized: it reads every robot's
    state from the env, as the Robotarium's barrier certificates do). ``act(observations)`` returns the filtered
    actions; :attr:`interventions` counts the steps where the filter changed an action and :attr:`infeasible` those
    where a barrier condition needed a slack above 1e-6."""

    def __init__(self, env: Any, policy: Any, safety: SafetyFilter) -> None:
        self.env, self.policy, self.safety = env, policy, safety
        self.interventions = 0
        self.infeasible = 0

    def act(self, observations: Mapping[str, Any]) -> dict[str, NDArray]:
        """The policy's actions for ``observations``, the followers' made safe."""
        proposed = self.policy.act(observations)
        robots = list(self.env.robots)
        actions = np.array([np.asarray(proposed.get(agent, np.zeros(2)), dtype=np.float64) for agent in robots])
        controlled = np.array([agent != robots[0] and agent in proposed for agent in robots])
        safe = self.safety.filter(np.asarray(self.env.states)[:, :5], actions, controlled)
        self.interventions += int(self.safety.last_active and not np.allclose(safe, np.clip(actions, -1, 1)))
        self.infeasible += int(self.safety.last_slack > 1e-6)
        return {agent: safe[robots.index(agent)].astype(np.float32) for agent in proposed}
