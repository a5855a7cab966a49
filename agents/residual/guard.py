r"""How the residual is combined with the PBC: :func:`combine` executes
:math:`\operatorname{clip}(a_\mathrm{PBC} + s\,a_\mathrm{RL}, -1, 1)`, or with the passivity guard
(:func:`guard_residual`) a residual whose input never injects energy into the PBC's shaped storage,
:math:`\bar y^\top\Delta u \le 0`; :func:`base_terms` is what it needs from the base policy (its action and passive
output), and :func:`check_scale` and :func:`check_guard` validate the scale and the guard's base policy.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["guard_residual", "combine", "base_terms", "SampledDataTerms", "check_scale", "check_guard"]


class SampledDataTerms:
    """What the discrete passivity guard needs in place of ȳ when the base PBC is sampled-data
    (``for_env(env, sampled_data=True)``): the base policy and the observation batch
    (:func:`baselines.sampled_data.discrete_guard`)."""

    def __init__(self, base_policy: Any, observation: NDArray) -> None:
        self.base_policy = base_policy
        self.observation = np.atleast_2d(np.asarray(observation, dtype=np.float64))


def check_scale(scale: float) -> float:
    """``scale`` as a float if it is finite and > 0, else a ``ValueError``."""
    scale = float(scale)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0 (fraction of the action range), got {scale!r}")
    return scale


def guard_residual(
    base_action: ArrayLike, residual_delta: ArrayLike, output: ArrayLike, action_limits: ArrayLike
) -> NDArray[np.float32]:
    r"""The passivity-guarded residual: an action change :math:`\Delta a` whose input never injects energy.

    With the base action :math:`a_\mathrm{PBC} \in [-1, 1]^2`, the passive output :math:`\bar y` of the PBC's
    storage :math:`\hat H` (:meth:`baselines.policy.ObservationPolicy.passive_output`) and the action limits
    :math:`L`, the residual input is :math:`\Delta u = L \odot \Delta a`, so :math:`\bar y^\top\Delta u =
    g^\top\Delta a` with :math:`g = L \odot \bar y`. The guard returns

    .. math::

        \Delta a' = t\,\Bigl(\Delta a - \frac{\max(g^\top\Delta a,\ 0)}{|g|^2}\,g\Bigr), \qquad
        t = \max\{\tau \in [0, 1] : a_\mathrm{PBC} + \tau\,\Delta a_\pi \in [-1, 1]^2\},

    (:math:`\Delta a_\pi` the bracket; :math:`g = 0` leaves :math:`\Delta a` unchanged: then every input gives
    :math:`\bar y^\top\Delta u = 0`): the Euclidean projection onto the half-space :math:`g^\top\Delta a \le 0`,
    then the largest shrink that keeps the executed action in the box. The half-space is a cone through 0, so the
    shrink keeps :math:`g^\top\Delta a' \le 0`, and :math:`t \ge 0` exists because :math:`a_\mathrm{PBC}` is
    inside the box. Theorem 1 (:mod:`baselines.theorem1`) then gives, for *any* residual, in continuous time under
    the nominal model,

    .. math::

        \frac{d\hat H}{dt} = -\bar y^\top C\bar y + \bar y^\top\Delta u' \le -\bar y^\top C\bar y .

    A residual that already satisfies :math:`g^\top\Delta a \le 0` and keeps the action in the box is returned
    unchanged (0 stays exactly 0). Computed in float64; the float32 result meets the inequality up to its rounding
    (:math:`|g^\top\Delta a'| \lesssim 10^{-7}|g||\Delta a'|` where the projection is active).

    Args:
        base_action: :math:`a_\mathrm{PBC}`, shape (…, 2), inside [−1, 1]².
        residual_delta: :math:`\Delta a` = scale · a_RL, shape (…, 2).
        output: :math:`\bar y` at the observation that gave ``base_action``, shape (…, 2).
        action_limits: :math:`L` (N, N·m), shape (2,).

    Returns:
        :math:`\Delta a'`, float32, the broadcast shape of the inputs.
    """
    base = np.asarray(base_action, dtype=np.float64)
    delta = np.asarray(residual_delta, dtype=np.float64)
    g = np.asarray(action_limits, dtype=np.float64) * np.asarray(output, dtype=np.float64)
    power = np.sum(g * delta, axis=-1, keepdims=True)  # gᵀΔa = ȳᵀΔu
    norm2 = np.sum(g * g, axis=-1, keepdims=True)
    excess = np.where(power > 0.0, power, 0.0) / np.where(norm2 > 0.0, norm2, 1.0)
    projected = delta - excess * g
    # largest t in [0, 1] with |a_PBC + t Δa|_∞ ≤ 1, per component: t ≤ (±1 − a_i)/Δa_i where Δa_i ≠ 0
    room = np.where(projected > 0.0, 1.0 - base, -1.0 - base)
    ratio = np.where(projected != 0.0, room / np.where(projected != 0.0, projected, 1.0), 1.0)
    shrink = np.clip(np.min(ratio, axis=-1, keepdims=True), 0.0, 1.0)
    return (shrink * projected).astype(np.float32)


def combine(
    base_action: NDArray,
    residual_action: NDArray,
    scale: float,
    passivity_guard: bool = False,
    output: NDArray | SampledDataTerms | None = None,
    action_limits: ArrayLike | None = None,
    gate: NDArray | None = None,
) -> NDArray[np.float32]:
    """The executed action, float32: ``clip(base + scale · residual, −1, 1)`` (base + scale · 0 is base, bit for bit).

    ``gate``: a factor in [0, 1] per row (shape ``(..., 1)``, :func:`agents.residual.gate.slip_gate`) that multiplies
    the residual first; the guard then acts on the gated residual.

    With ``passivity_guard``: ``clip(base + guard_residual(base, scale · residual, output, action_limits), −1, 1)``
    (:func:`guard_residual`; the clip only absorbs float32 rounding), which needs ``output`` (ȳ) and
    ``action_limits``; with a sampled-data base (``output`` a :class:`SampledDataTerms`), its discrete form
    :func:`baselines.sampled_data.discrete_guard`: the next sample's storage never exceeds the base action's.
    """
    base_action = np.asarray(base_action, dtype=np.float32)
    residual = np.asarray(residual_action, dtype=np.float32)
    if gate is not None:
        residual = np.asarray(gate, dtype=np.float32) * residual
    if not passivity_guard:
        return np.clip(base_action + np.float32(scale) * residual, -1.0, 1.0).astype(np.float32)
    if output is None or action_limits is None:
        raise ValueError("combine with passivity_guard=True needs the passive output and the action limits")
    if isinstance(output, SampledDataTerms):
        from baselines.sampled_data import discrete_guard

        single = base_action.ndim == 1
        delta = discrete_guard(
            output.base_policy,
            output.observation,
            np.atleast_2d(base_action),
            np.atleast_2d(np.float32(scale) * residual),
        )
        delta = delta[0] if single else delta
    else:
        delta = guard_residual(base_action, np.float32(scale) * residual, output, action_limits)
    return np.clip(base_action + delta, -1.0, 1.0).astype(np.float32)


def check_guard(passivity_guard: bool, base_policy: Any) -> bool:
    """``passivity_guard`` as a bool, checking that the base policy has a passive output and action limits."""
    if not passivity_guard:
        return False
    from baselines.policy import ObservationPolicy

    has_output = callable(getattr(base_policy, "passive_output", None))
    if isinstance(base_policy, ObservationPolicy):
        has_output = type(base_policy).output is not ObservationPolicy.output
    if not has_output or getattr(base_policy, "action_limits", None) is None:
        raise ValueError(
            f"passivity_guard=True needs a base policy with passive_output (the PBC's passive output ȳ) and "
            f"action_limits; {type(base_policy).__name__} has none"
        )
    return True


def base_terms(base_policy: Any, observation: NDArray, passivity_guard: bool = False):
    """``(a_PBC(o) float32, ȳ(o) or None)``: what :func:`combine` needs from the base policy, for one observation
    or a batch (ȳ only with ``passivity_guard``). The wrapper, the vec-env and the agent all call this."""
    base_action, _ = base_policy.predict(observation, deterministic=True)
    base_action = np.asarray(base_action, dtype=np.float32)
    if passivity_guard and getattr(base_policy, "sampled_data", False):
        return base_action, SampledDataTerms(base_policy, observation)
    output = np.asarray(base_policy.passive_output(observation), dtype=np.float64) if passivity_guard else None
    return base_action, output
