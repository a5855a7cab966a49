r"""The control structure of Theorem 1, shared by every PBC law in this package.

Given the kinetic-energy shaping term :math:`\gamma(q,t)`, the coordinate change :math:`\bar q = \Psi(q,t)`
solving PDE (14) and a potential :math:`W(\bar q, t)`, the closed-loop storage function is

.. math::

    \hat H = \tfrac12 |\bar p|^2 + W(\bar q, t), \qquad \bar p = M^{1/2}\nu + \gamma, \qquad
    \bar y = M^{-1/2}\bar p = \nu + M^{-1/2}\gamma .

Differentiating along the plant :math:`M\dot\nu = (J_{22} - R_{22})\nu + u` (docs/errata.md, errata 1–2) and
choosing

.. math::

    u = (J_{22} - R_{22})M^{-1/2}\gamma - M^{1/2}\dot\gamma
        - \bigl(\tfrac{\partial\Psi}{\partial q}J_{12}\bigr)^{\!\top}\nabla W(\bar q) - C\bar y,
    \qquad \dot\gamma = \tfrac{\partial\gamma}{\partial q}J_{12}\nu + \tfrac{\partial\gamma}{\partial t},

gives, when :math:`R_{22}` is the plant's damping, exactly

.. math::

    \frac{d\hat H}{dt} = -\bar y^\top (C + R_{22})\,\bar y + \frac{\partial W}{\partial t},

because :math:`M^{-1/2}J_{22}M^{-1/2}` is skew and (14) makes :math:`\dot{\bar q} = \tfrac{\partial\Psi}{\partial q}
J_{12} M^{-1/2}\bar p`. This is the paper's :math:`\hat u = -C\bar y` of (16)–(17) with the input changes of
(11) and (16) written out for :math:`G = I_2`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs.arrays import stack_last
from pbc_envs.dynamics import RobotParams, inertia_sqrt, interconnection_product

__all__ = ["shaped_momentum", "passive_output", "passivity_based_input", "potential_force", "storage_function"]


def shaped_momentum(nu: NDArray[np.float64], gamma: NDArray[np.float64], params: RobotParams) -> NDArray[np.float64]:
    """p̄ = M^{1/2} ν + γ, shape (N, 2)."""
    return inertia_sqrt(params) * nu + gamma


def passive_output(nu: NDArray[np.float64], gamma: NDArray[np.float64], params: RobotParams) -> NDArray[np.float64]:
    """ȳ = M^{-1/2} p̄ = ν + M^{-1/2} γ, the passive output of the shaped storage, shape (N, 2)."""
    return nu + gamma / inertia_sqrt(params)


def storage_function(
    nu: NDArray[np.float64], gamma: NDArray[np.float64], potential: NDArray[np.float64], params: RobotParams
) -> NDArray[np.float64]:
    """Ĥ = ½|p̄|² + W, shape (N,)."""
    shaped = shaped_momentum(nu, gamma, params)
    return 0.5 * np.sum(shaped**2, axis=-1) + potential


def passivity_based_input(
    q: NDArray[np.float64],
    nu: NDArray[np.float64],
    gamma: NDArray[np.float64],
    gamma_rate: NDArray[np.float64],
    psi_jacobian: NDArray[np.float64],
    potential_gradient: NDArray[np.float64],
    damping_gain: NDArray[np.float64],
    params: RobotParams,
    nominal_damping: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """Generalized force/torque u (N, 2) of the Theorem 1 law (formula in the module docstring).

    Args:
        q: Poses (N, 3). nu: body velocities (N, 2).
        gamma: γ (N, 2). gamma_rate: total derivative γ̇ along the motion (N, 2).
        psi_jacobian: ∂Ψ/∂q (N, k, 3). potential_gradient: ∇W(q̄) (N, k).
        damping_gain: C, (2, 2) or (N, 2, 2), symmetric positive definite.
        params: Nominal robot parameters. nominal_damping: the R22 diagonal the controller assumes.
    """
    sqrt_inertia = inertia_sqrt(params)
    scaled_gamma = gamma / sqrt_inertia  # M^{-1/2} γ
    # (J22 − R22) M^{-1/2} γ with J22 = [[0, m d ω], [−m d ω, 0]]
    interconnection_term = interconnection_product(nu[..., 1], scaled_gamma, params, nominal_damping)
    output = passive_output(nu, gamma, params)  # ȳ
    injection = output @ np.swapaxes(damping_gain, -1, -2)  # C ȳ
    force = potential_force(q, psi_jacobian, potential_gradient, params)
    return interconnection_term - sqrt_inertia * gamma_rate - force - injection


def potential_force(
    q: NDArray[np.float64],
    psi_jacobian: NDArray[np.float64],
    potential_gradient: NDArray[np.float64],
    params: RobotParams,
) -> NDArray[np.float64]:
    """(∂Ψ/∂q J12)ᵀ ∇W (N, 2): the generalized force of the potential W(q̄) on the body velocities."""
    # J12ᵀ (∂Ψ/∂qᵀ ∇W), with J12ᵀ written out (no (N, 3, 2) matrices)
    pose_force = np.einsum("...kj,...k->...j", psi_jacobian, potential_gradient)
    cos, sin = np.cos(q[..., 2]), np.sin(q[..., 2])
    return stack_last(
        [
            cos * pose_force[..., 0] + sin * pose_force[..., 1],
            params.d * (cos * pose_force[..., 1] - sin * pose_force[..., 0]) + pose_force[..., 2],
        ]
    )
