r"""Energy shaping with a learned potential: a second term of W that any parameters keep a valid Theorem 1 law.

With the preset's γ, Ψ and damping, Theorem 1 (:mod:`baselines.theorem1`) holds for any potential W(q̄) ≥ 0 whose
minimum is the target; writing z for the argument of the preset's W (z = Ψ(q, t) for the stabilizer,
z = Ψ(q, t) − q̄_d for the tracker, 0 at the target),

.. math::

    W_\phi(z) = \tfrac12 z^\top K z + w_\phi(z), \qquad
    w_\phi(z) = |h_\phi(z) - h_\phi(0)|^2, \qquad h_\phi(z) = B\tanh(Az + a),

    \nabla w_\phi(z) = 2\,J_h(z)^\top\bigl(h_\phi(z) - h_\phi(0)\bigr), \qquad
    J_h(z) = B\,\operatorname{diag}\bigl(1 - \tanh^2(Az + a)\bigr)A,

so :math:`w_\phi \ge 0`, :math:`w_\phi(0) = 0` and :math:`\nabla w_\phi(0) = 0` for **every** φ = (A, a, B): the
target stays the unique minimum of :math:`W_\phi` (the quadratic term is positive elsewhere) and the input

.. math::

    u_\phi(o) = u_0(o) - (\Psi_q J_{12})^\top\nabla w_\phi(z), \qquad
    \hat H_\phi = \hat H_0 + w_\phi(z), \qquad \frac{d\hat H_\phi}{dt} = -\bar y^\top C\bar y

(:math:`u_0`, :math:`\hat H_0`: the preset's law and storage; W does not depend on t, so no
:math:`\partial W/\partial t` term). The gradient is written out (the network is two layers) rather than taken
by autograd: the same function, no torch at run time. B = 0 gives the preset exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.theorem1 import potential_force

__all__ = ["PotentialShape", "ShapedPBC"]

#: Width of z, the argument of W (both laws: two position and two heading coordinates).
COORDINATES = 4


@dataclass(frozen=True)
class PotentialShape:
    """w_φ(z) = |B tanh(Az + a) − B tanh(a)|² (module docstring); ``A`` (H, 4), ``a`` (H,), ``B`` (m, H)."""

    A: tuple
    a: tuple
    B: tuple

    @classmethod
    def from_vector(cls, theta: ArrayLike, hidden: int = 8, outputs: int = 2) -> PotentialShape:
        """The shape of a flat parameter vector of length ``hidden · (4 + 1) + outputs · hidden``."""
        theta = np.asarray(theta, dtype=np.float64)
        sizes = (hidden * COORDINATES, hidden, outputs * hidden)
        if theta.shape != (sum(sizes),) or not np.all(np.isfinite(theta)):
            raise ValueError(f"theta must be {sum(sizes)} finite numbers (hidden={hidden}, outputs={outputs})")
        A, a, B = np.split(theta, np.cumsum(sizes)[:-1])
        return cls(
            tuple(map(tuple, A.reshape(hidden, COORDINATES))), tuple(a), tuple(map(tuple, B.reshape(outputs, hidden)))
        )

    @classmethod
    def size(cls, hidden: int = 8, outputs: int = 2) -> int:
        """Length of the flat parameter vector."""
        return hidden * (COORDINATES + 1) + outputs * hidden

    def _layers(self):
        return np.asarray(self.A), np.asarray(self.a), np.asarray(self.B)

    def value(self, z: NDArray) -> NDArray[np.float64]:
        """w_φ(z), shape (N,)."""
        A, a, B = self._layers()
        difference = np.tanh(z @ A.T + a) @ B.T - np.tanh(a) @ B.T
        return np.sum(difference**2, axis=-1)

    def gradient(self, z: NDArray) -> NDArray[np.float64]:
        """∇w_φ(z) = 2 J_hᵀ(h(z) − h(0)), shape (N, 4)."""
        A, a, B = self._layers()
        hidden = np.tanh(z @ A.T + a)
        difference = hidden @ B.T - np.tanh(a) @ B.T  # (N, m)
        back = (difference @ B) * (1.0 - hidden**2)  # (N, H)
        return 2.0 * back @ A


class ShapedPBC:
    """A Theorem 1 law with the learned term w_φ added to its potential; SB3's ``predict`` protocol.

    Args:
        base: The preset law (:class:`~baselines.PBCStabilizer` or :class:`~baselines.PBCTracker`).
        shape: The learned term (:class:`PotentialShape`).
    """

    def __init__(self, base: Any, shape: PotentialShape) -> None:
        self.base = base
        self.shape = shape
        self.action_limits = base.action_limits
        self.observation_dim = base.observation_dim

    def control(self, observation: NDArray) -> NDArray[np.float64]:
        observation, _ = self.base._as_batch(observation)  # the base law's width check
        q, z, jacobian = self.base.potential_coordinates(observation)
        return self.base.control(observation) - potential_force(q, jacobian, self.shape.gradient(z), self.base.params)

    def storage(self, observation: NDArray) -> NDArray[np.float64]:
        observation, _ = self.base._as_batch(observation)
        _, z, _ = self.base.potential_coordinates(observation)
        return self.base.storage(observation) + self.shape.value(z)

    def potential(self, observation: ArrayLike) -> NDArray[np.float64]:
        """(½zᵀKz + w_φ(z)) at observations (N,): the shaped potential (for the figures)."""
        obs = np.atleast_2d(np.asarray(observation, dtype=np.float64))
        _, z, _ = self.base.potential_coordinates(obs)
        weights = getattr(self.base.gains, "component_weights", None)
        if weights is None:
            weights = self.base.gains.potential_weights
        return 0.5 * np.sum(weights * z**2, axis=-1) + self.shape.value(z)

    def predict(self, observation: ArrayLike, state: Any = None, episode_start: Any = None, deterministic=True):
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        action = np.clip(self.control(batch) / self.action_limits, -1.0, 1.0).astype(np.float32)
        return (action[0] if single else action), state

    def storage_function(self, observation: ArrayLike):
        obs = np.asarray(observation, dtype=np.float64)
        values = self.storage(obs[None] if obs.ndim == 1 else obs)
        return float(values[0]) if obs.ndim == 1 else values

    def passive_output(self, observation: ArrayLike):
        return self.base.passive_output(observation)
