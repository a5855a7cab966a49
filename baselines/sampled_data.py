r"""Sampled-data PBC: a storage that never rises from one control period to the next (nominal model, ZOH).

Theorem 1 gives :math:`\dot{\hat H} = -\bar y^\top C\bar y \le 0` in continuous time. An env holds each input for
one control period :math:`\Delta t` (zero-order hold), and over a period the continuous-time law can let
:math:`\hat H` rise (at :math:`\Delta t = 0.05` s the paper's tracker does in about one step in ten). The
sampled-data option of every PBC (``for_env(env, sampled_data=True)``) keeps the law and corrects it only where
the next sample would rise:

.. math::

    \hat H^+(u) = \hat H\bigl(\Phi_{\Delta t}(o_k, u)\bigr), \qquad
    A_k = \{a_c\} \cup \bigl\{\operatorname{clip}(a_c + \tau s, -1, 1) : \tau \in \mathcal T,\
    s \in \{-\mathcal H^{-1}\nabla_a\hat H^+,\ -\nabla_a\hat H^+/|\nabla_a\hat H^+|\}\bigr\}, \qquad
    a_k = \operatorname*{arg\,min}\{|a - a_c| : a \in A_k,\ \hat H^+(a) \le \hat H(o_k) - \varepsilon_k\},

with :math:`a_c` the continuous-time law's normalized action (clipped to the box), :math:`\Phi_{\Delta t}` the
nominal model over one period — the env's own integrator (RK4 with its ``substeps``) on the controller's nominal
plant, and the exogenous signals as the observation states them (the phase :math:`wt` advances by
:math:`w\Delta t`, a reference or a leader moves as a robot with its observed velocity and constant observed
acceleration; a tracker built by ``for_env`` follows the env's reference path) — the candidates on the Newton line
(gradient and Hessian :math:`\mathcal H` of :math:`\hat H^+` at :math:`a_c` by central differences) and the
steepest-descent line, :math:`\mathcal T = \{2^{-14}, \dots, 2\}` (so :math:`a_k = a_c`, the continuous law,
wherever it does not rise), and the margin
:math:`\varepsilon_k = \max\bigl(\rho\,\hat H(o_k),\ 4\sum_j |\hat H(o_k + s_j e_j) - \hat H(o_k)|\bigr)`,
:math:`\rho = 10^{-6}`, :math:`s_j` the float32 spacing at entry j: the storage is evaluated on float32
observations, and both the start and the next sample are rounded.
A state where no candidate satisfies the inequality *with its margin* (the law saturates the box, the storage is at
a point the held input cannot leave downhill, or near convergence the margin exceeds any decrease the box allows)
takes the line candidate with the lowest :math:`\hat H^+` and is flagged in :attr:`last_infeasible` of the
policy; a flagged step need not rise (its candidate may still lower Ĥ, by less than ε).

**What is guaranteed.** Under the nominal model (the env's plant equals the controller's parameters, no damping it
does not know, no sensor noise, no delay) and for references whose acceleration is constant over a period (the
line and the circle), :math:`\hat H(o_{k+1}) \le \hat H(o_k)` at every step the search succeeds, up to the float32
rounding the margin covers; the tests and ``pbc-eval`` count the rises (> 1e-9) and the flagged steps. Outside it
(a mismatched plant, a delay, noise, a leader whose input changes within the period) the prediction is wrong by the
mismatch and rises can occur; ``pbc-eval`` reports them under ``combined``.

Each law supplies :meth:`~baselines.policy.ObservationPolicy.advance` (the predicted next observation under
:math:`\Phi_{\Delta t}`); :func:`sampled_data_input` is the search, shared by all of them and by the discrete form
of the residual agents' passivity guard (:func:`discrete_guard`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbc_envs.dynamics import RobotParams, rk4_step

__all__ = [
    "MARGIN",
    "STEP_SIZES",
    "advance_robot",
    "advance_moving_frame",
    "pose_rows",
    "predicted_storage",
    "rounding_margin",
    "sampled_data_input",
    "discrete_guard",
]

#: ρ of the margin ε = max(ρ Ĥ(o_k), rounding margin): the relative part.
MARGIN = 1e-6
#: The rounding part of the margin: this many times Ĥ's first-order change over one float32 spacing per entry.
ROUNDING_FACTOR = 4.0
#: 𝒯: the steps along the descent direction, in units of the normalized action (0 first: the continuous law).
STEP_SIZES = np.concatenate([[0.0], 2.0 ** np.arange(-14, 2)])
#: Central-difference step of the gradient and Hessian of Ĥ⁺, in normalized action.
_DIFFERENCE_STEP = 1e-3


def advance_robot(q: NDArray, nu: NDArray, inputs: NDArray, policy: Any) -> tuple[NDArray, NDArray]:
    """The controller's nominal plant over ``policy.dt`` under ``inputs`` (N, 2), the env's RK4 and substeps:
    ``(q⁺ (N, 3), ν⁺ (N, 2))``."""
    state = np.concatenate([q, nu], axis=-1)
    new = rk4_step(state, inputs, policy.params, policy.dt, policy.substeps, policy.nominal_damping)
    return new[..., :3], new[..., 3:]


def pose_rows(q: NDArray, nu: NDArray) -> NDArray[np.float64]:
    """``[x, y, cos θ, sin θ, v, ω]`` (N, 6): the first six entries of every observation of a robot."""
    return np.concatenate([q[..., :2], np.cos(q[..., 2:3]), np.sin(q[..., 2:3]), nu], axis=-1)


def advance_moving_frame(
    pose: NDArray, velocity: NDArray, acceleration: NDArray, params: RobotParams, dt: float, substeps: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pose and body velocity of a frame moving as a robot (q̇ = J12(θ)ν) with constant ν̇ over ``dt``.

    RK4 with ``substeps`` steps, as the env's plant; exact for constant ν (the circle, the line) up to RK4's
    error. Shapes (N, 3), (N, 2), (N, 2) -> (N, 3), (N, 2).
    """
    h = dt / substeps
    x, y, theta = pose[..., 0], pose[..., 1], pose[..., 2]
    v, omega = velocity[..., 0], velocity[..., 1]
    a_v, a_omega = acceleration[..., 0], acceleration[..., 1]
    d = params.d

    def rate(theta, v, omega):
        cos, sin = np.cos(theta), np.sin(theta)
        return v * cos - d * omega * sin, v * sin + d * omega * cos, omega

    for _ in range(substeps):
        k1 = rate(theta, v, omega)
        k2 = rate(theta + 0.5 * h * k1[2], v + 0.5 * h * a_v, omega + 0.5 * h * a_omega)
        k3 = rate(theta + 0.5 * h * k2[2], v + 0.5 * h * a_v, omega + 0.5 * h * a_omega)
        k4 = rate(theta + h * k3[2], v + h * a_v, omega + h * a_omega)
        x = x + h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        y = y + h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        theta = theta + h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        v, omega = v + h * a_v, omega + h * a_omega
    return np.stack([x, y, theta], axis=-1), np.stack([v, omega], axis=-1)


def predicted_storage(policy: Any, observation: NDArray, action: NDArray) -> NDArray[np.float64]:
    """Ĥ⁺: the policy's storage at its predicted next observation under normalized ``action`` (N, 2)."""
    inputs = np.asarray(action, dtype=np.float64) * policy.action_limits
    return policy.storage(policy.advance(observation, inputs))


def _search(policy: Any, observation: NDArray, start: NDArray, bound: NDArray) -> tuple[NDArray, NDArray]:
    """The feasible candidate (Ĥ⁺ ≤ ``bound``) closest to ``start`` (N, 2) on the Newton and steepest-descent
    lines of Ĥ⁺, else the candidate with the lowest Ĥ⁺; returns ``(actions, infeasible)``."""
    n, h = len(observation), _DIFFERENCE_STEP
    offsets = h * np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [1, -1], [-1, 1], [-1, -1], [0, 0]])
    values = predicted_storage(
        policy, np.tile(observation, (len(offsets), 1)), (start[None] + offsets[:, None]).reshape(-1, 2)
    ).reshape(len(offsets), n)
    gradient = np.stack([values[0] - values[1], values[2] - values[3]], axis=-1) / (2 * h)
    h11 = (values[0] - 2 * values[8] + values[1]) / h**2
    h22 = (values[2] - 2 * values[8] + values[3]) / h**2
    h12 = (values[4] - values[5] - values[6] + values[7]) / (4 * h**2)
    det = h11 * h22 - h12**2
    convex = (det > 0) & (h11 > 0)
    safe = np.where(convex, det, 1.0)
    newton = -np.stack([h22 * gradient[:, 0] - h12 * gradient[:, 1], h11 * gradient[:, 1] - h12 * gradient[:, 0]], -1)
    newton = np.where(convex[:, None], newton / safe[:, None], 0.0)
    norm = np.linalg.norm(gradient, axis=-1, keepdims=True)
    descent = -gradient / np.where(norm > 0.0, norm, 1.0)
    steps = STEP_SIZES[1:]
    lines = np.concatenate([steps[:, None, None] * newton[None], steps[:, None, None] * descent[None]])  # (2S, N, 2)
    candidates = np.clip(start[None] + lines, -1.0, 1.0)
    values = predicted_storage(policy, np.tile(observation, (len(candidates), 1)), candidates.reshape(-1, 2)).reshape(
        len(candidates), n
    )
    feasible = values <= bound[None]
    distance = np.where(feasible, np.linalg.norm(candidates - start[None], axis=-1), np.inf)
    found = feasible.any(axis=0)
    choice = np.where(found, distance.argmin(axis=0), values.argmin(axis=0))
    return candidates[choice, np.arange(n)], np.logical_not(found)


def rounding_margin(policy: Any, observation: NDArray) -> NDArray[np.float64]:
    """How much the float32 rounding of an observation can move Ĥ: ``ROUNDING_FACTOR · Σ_j |Ĥ(o + s_j e_j) − Ĥ(o)|``
    with s_j the float32 spacing at o_j (the start and the next sample are both rounded), shape (N,)."""
    obs = np.asarray(observation, dtype=np.float64)
    n, width = obs.shape
    spacing = np.spacing(np.abs(obs).astype(np.float32)).astype(np.float64)
    shifted = np.repeat(obs[None], width, axis=0)  # (width, N, width)
    shifted[np.arange(width), :, np.arange(width)] += spacing.T
    values = policy.storage(shifted.reshape(-1, width)).reshape(width, n)
    return ROUNDING_FACTOR * np.sum(np.abs(values - policy.storage(obs)[None]), axis=0)


def sampled_data_input(policy: Any, observation: NDArray) -> NDArray[np.float64]:
    """The sampled-data law's input u (N, 2) for an observation batch (formula in the module docstring); sets
    ``policy.last_infeasible`` (N,) to the rows where no candidate keeps Ĥ⁺ ≤ Ĥ − ε."""
    limits = policy.action_limits
    action = np.clip(policy.control(observation) / limits, -1.0, 1.0)
    current = policy.storage(observation)
    bound = current - np.maximum(MARGIN * np.abs(current), rounding_margin(policy, observation))
    rises = predicted_storage(policy, observation, action) > bound
    infeasible = np.zeros(len(observation), dtype=bool)
    if rises.any():
        corrected, infeasible[rises] = _search(policy, observation[rises], action[rises], bound[rises])
        action[rises] = corrected
    policy.last_infeasible = infeasible
    return action * limits


def discrete_guard(policy: Any, observation: NDArray, base_action: NDArray, delta: NDArray) -> NDArray[np.float32]:
    r"""The residual's action change cut back until the next sample's storage does not rise.

    With a sampled-data base policy (:func:`sampled_data_input`), the guarded change is :math:`\beta^*\Delta a`,
    :math:`\beta^* = \max\{\beta \in \{1, \tfrac12, \dots, 2^{-10}, 0\} : \hat H^+(a_\mathrm{PBC} + \beta\Delta a)
    \le \hat H^+(a_\mathrm{PBC})\}` — the discrete counterpart of :math:`\bar y^\top\Delta u \le 0`: the residual
    never makes the next sample's storage higher than the base action does (β = 0 always qualifies, so the
    guarantee is the base's).
    """
    base = np.asarray(base_action, dtype=np.float64)
    delta = np.asarray(delta, dtype=np.float64)
    obs = np.asarray(observation, dtype=np.float64)
    n = len(obs)
    betas = np.concatenate([2.0 ** -np.arange(0, 11), [0.0]])
    candidates = np.clip(base[None] + betas[:, None, None] * delta[None], -1.0, 1.0)
    values = predicted_storage(policy, np.tile(obs, (len(betas), 1)), candidates.reshape(-1, 2)).reshape(len(betas), n)
    allowed = values <= values[-1][None]
    first = allowed.argmax(axis=0)  # β = 0 is always allowed
    return (candidates[first, np.arange(n)] - base).astype(np.float32)
