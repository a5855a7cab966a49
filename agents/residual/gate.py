r"""The slip gate: a residual that acts only while the wheels slip, so that on a plant whose wheels grip it *is* its
base PBC.

Trained on a world where some floors slip and some do not, a residual learns one correction for the observations
both share: on the tracking task the traction world's flagship traded the nominal plant for the slipping ones
(position RMSE at nominal 0.134 → 0.15–0.19 m while the slipping plants improved, five seeds) and the do-no-harm
selection kept its base in every seed. Reading the encoders and the IMU (``features="sensors"``) did not change that
(two seeds, 0.5 M steps: 0.171 and 0.148 m at nominal): the correction is learnt for the transient *before* the
wheels slip, where the floors look alike. The gate removes it there. With the wheel encoders' readings
:math:`e_{L,R}` (:mod:`pbc_envs.sensors`) and the observation's body velocities :math:`\nu = (v, \omega)`, the
longitudinal slip of each wheel is the encoder reading minus its contact point's ground speed,

.. math::

    \varsigma = \max_i \bigl|e_i - w_i\bigr|, \qquad w_{L,R} = v \mp \tfrac{l}{2}\,\omega ,

and the executed residual is :math:`\gamma(\varsigma)\,s\,a_\mathrm{RL}` with

.. math::

    \gamma(\varsigma) = 1 - \exp\!\Bigl(-\frac{\max(\varsigma - w/2,\ 0)^2}{(w/2)^2}\Bigr) \in [0, 1),

zero up to half the gate width :math:`w` (m/s; a dead band above the float32 rounding of the readings, ~1e-6 m/s,
and the ``combined`` scenario's velocity noise, std 0.05 m/s), 0.63 at :math:`\varsigma = w`, 0.98 at
:math:`1.5\,w`. A robot whose wheels do not slip reads :math:`\varsigma = 0` up to rounding, so the gated residual
executes its base action bit for bit. The gate multiplies the residual before the passivity guard, which then acts
on the gated residual: the guard's certificate (:mod:`agents.residual.guard`) holds for any residual, gated or not.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.residual.features import SENSORS
from pbc_envs.traction import ground_speeds

__all__ = ["check_slip_gate", "gate_of", "wheel_slip_speed", "slip_gate"]

#: The largest gate width (m/s): wider than any wheel speed the envs reach, i.e. a gate that never opens.
MAX_GATE_WIDTH = 1e3


def check_slip_gate(width: float, features: str, base_policy: Any = None) -> float:
    """``width`` (m/s) as a float: 0 (no gate) or in (0, :data:`MAX_GATE_WIDTH`], the gate needing
    ``features="sensors"`` (the encoders it reads) and a base policy with the robot's parameters (``params.l``, the
    wheel track); else a ``ValueError`` naming the field."""
    if isinstance(width, bool) or not isinstance(width, (int, float, np.floating, np.integer)):
        raise TypeError(f"slip_gate must be a number (gate width, m/s), got {width!r}")
    width = float(width)
    if not (math.isfinite(width) and 0.0 <= width <= MAX_GATE_WIDTH):
        raise ValueError(f"slip_gate must be 0 (off) or a gate width in (0, {MAX_GATE_WIDTH:g}] m/s, got {width!r}")
    if width and features != "sensors":
        raise ValueError(f"slip_gate={width:g} reads the wheel encoders: it needs features='sensors', got {features!r}")
    if width and not hasattr(getattr(base_policy, "params", None), "l"):
        raise ValueError(
            f"slip_gate={width:g} needs a base PBC with the robot's parameters (its wheel track l); "
            f"{type(base_policy).__name__} has none"
        )
    return width


def gate_of(base_policy: Any, observation: ArrayLike, width: float) -> NDArray[np.float32] | None:
    """The gate of the residual at ``observation`` (:func:`slip_gate` with the base's wheel track), or None where
    ``width`` is 0 (no gate): what the wrapper, the vector env and the agent pass to
    :func:`agents.residual.guard.combine`."""
    return slip_gate(observation, base_policy.params.l, width) if width else None


def wheel_slip_speed(observation: ArrayLike, track: float) -> NDArray[np.float64]:
    """:math:`\\varsigma` (m/s), shape ``(...,)``: the larger wheel's |encoder reading − ground speed| of a sensed
    observation (the env's columns, whose 4–5 are ν = (v, ω), then :data:`SENSORS`' readings); ``track`` is the
    wheel track l (m)."""
    obs = np.asarray(observation, dtype=np.float64)
    readings = obs[..., obs.shape[-1] - SENSORS.dim :]
    left, right = SENSORS.columns().index("e_L"), SENSORS.columns().index("e_R")
    ground_left, ground_right = ground_speeds(obs[..., 4], obs[..., 5], track)
    return np.maximum(np.abs(readings[..., left] - ground_left), np.abs(readings[..., right] - ground_right))


def slip_gate(observation: ArrayLike, track: float, width: float) -> NDArray[np.float32]:
    """:math:`\\gamma(\\varsigma)`, float32, shape ``(..., 1)`` (it multiplies a residual of shape ``(..., 2)``);
    ``width`` :math:`w` > 0 (m/s)."""
    half = 0.5 * width
    excess = np.maximum(wheel_slip_speed(observation, track) - half, 0.0)
    return (-np.expm1(-((excess / half) ** 2)))[..., None].astype(np.float32)
