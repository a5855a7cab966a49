r"""Shared pieces of the classical baselines: the axle point and a computed-torque velocity loop.

**Axle point.** The paper's pose q = (x, y, θ) is the *mass centre*, a distance d ahead of the wheel axle, so its
lateral body velocity is d·ω (docs/errata.md, erratum 5) and the classical unicycle laws do not apply to it directly.
The axle midpoint

.. math::

    x_a = x - d\cos\theta, \qquad y_a = y - d\sin\theta
    \quad\Longrightarrow\quad \dot x_a = v\cos\theta, \quad \dot y_a = v\sin\theta, \quad \dot\theta = \omega

obeys the unicycle kinematics *exactly* with the same body velocities ν = (v, ω). A reference pose q_d with
:math:`\dot q_d = J_{12}(q_d)\nu_d` maps to an axle reference that is a unicycle trajectory with the same
(v_d, ω_d), and axle point + heading converge iff the mass-centre pose does (the map is a diffeomorphism of
SE(2)). The classical laws are therefore written for the axle point.

**Velocity loop** (Fierro & Lewis 1997 style computed torque). A kinematic law gives the velocity command
:math:`\nu_c`; with the plant :math:`M\dot\nu = (J_{22}(\nu) - R_{22})\nu + u`,

.. math::

    u = M\bigl(\dot\nu_c + K_v(\nu_c - \nu)\bigr) - (J_{22}(\nu) - R_{22})\nu
    \quad\Longrightarrow\quad \dot e_\nu = -K_v e_\nu, \quad e_\nu = \nu - \nu_c,

on the nominal model, where :math:`\dot\nu_c` is the derivative of the command along the measured motion
(feedforward of the reference velocity derivative included), and
:math:`J_{22}(\nu)\nu = [m d \omega^2, -m d \omega v]`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs.dynamics import RobotParams, interconnection_product

__all__ = ["axle_pose", "computed_torque", "positive_gain"]


def positive_gain(value: float, name: str) -> float:
    """Return ``value`` as float if finite and > 0, else raise ``ValueError`` naming ``name``."""
    number = float(value)
    if not (np.isfinite(number) and number > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return number


def axle_pose(pose: NDArray[np.float64], d: float | NDArray[np.float64]) -> NDArray[np.float64]:
    """Axle-midpoint pose (x − d cos θ, y − d sin θ, θ) of mass-centre poses, shape (..., 3)."""
    pose = np.asarray(pose, dtype=np.float64)
    theta = pose[..., 2]
    return np.stack([pose[..., 0] - d * np.cos(theta), pose[..., 1] - d * np.sin(theta), theta], axis=-1)


def computed_torque(
    nu: NDArray[np.float64],
    nu_command: NDArray[np.float64],
    nu_command_rate: NDArray[np.float64],
    velocity_gain: NDArray[np.float64],
    params: RobotParams,
    nominal_damping: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """u = M(ν̇_c + K_v(ν_c − ν)) − (J22(ν) − R22)ν, shape (N, 2) (formula in the module docstring)."""
    inertia = np.array([params.mass_tilde, params.inertia_tilde])
    drift = interconnection_product(nu[..., 1], nu, params, nominal_damping)  # (J22(ν) − R22) ν
    return inertia * (nu_command_rate + velocity_gain * (nu_command - nu)) - drift
