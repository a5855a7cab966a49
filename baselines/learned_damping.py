r"""Damping injection with a state-dependent damping matrix: the part of Theorem 1 a learner may choose freely.

Theorem 1 (:mod:`baselines.theorem1`) gives :math:`\dot{\hat H} = -\bar y^\top C\bar y` for *any* symmetric
:math:`C \succ 0`, and the input is affine in C: with the preset's law :math:`u_0(o)` (its C₀, γ, Ψ and W)

.. math::

    u(o, C) = u_0(o) + (C_0 - C)\,\bar y(o), \qquad
    \frac{d\hat H}{dt} = -\bar y^\top C\,\bar y \le -c_{\min}|\bar y|^2 .

A learner's action :math:`a \in [-1, 1]^3` picks C through a Cholesky factor around the preset's,

.. math::

    C(a) = c_{\min} I + (L_0 + s A)(L_0 + s A)^\top, \qquad
    A = \begin{bmatrix} a_1 & 0 \\ a_3 & a_2 \end{bmatrix}, \qquad
    L_0 L_0^\top = C_0 - c_{\min} I,

so :math:`C(0) = C_0` (an untrained, zero-initialized learner is the preset), :math:`C(a) \succeq c_{\min} I`
(bounded away from 0) and :math:`\lambda_{\max}(C(a)) \le c_{\min} + (|L_0|_2 + \sqrt3\,s)^2` (bounded above) for
every action. Hence **every** policy that outputs a — trained or not — keeps the storage non-increasing in continuous
time under the nominal model while the input stays inside the action box (the certificate; tested with random
untrained networks along ``solve_ivp`` trajectories, input not clipped). The env clips the input to its box, and a
larger C saturates sooner: a saturated step is outside the certificate, as for the preset. What it cannot do: move
the equilibrium, reshape the potential, or push energy in; a plant mismatch enters as it does for the preset.

Defaults: :math:`c_{\min} = 0.1\,\lambda_{\min}(C_0)`, :math:`s = \sqrt{\lambda_{\max}(C_0)}` (C can grow to
about 5.5–6.5 × the preset's largest damping, as measured for the paper and tuned presets, and shrink to a tenth of
its smallest).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["DampingParameterization", "damping_input"]

#: Entries of the learner's action: (a₁, a₂, a₃) of the factor A.
ACTION_DIM = 3


@dataclass(frozen=True)
class DampingParameterization:
    """C(a) = c_min I + (L₀ + sA)(L₀ + sA)ᵀ around a preset C₀ (module docstring).

    Attributes:
        preset: C₀, the base law's damping (2×2 SPD).
        minimum: c_min > 0, below λ_min(C₀) (default 0.1 λ_min(C₀)).
        spread: s > 0 (default √λ_max(C₀)).
    """

    preset: tuple[tuple[float, float], tuple[float, float]]
    minimum: float
    spread: float

    @classmethod
    def around(
        cls, preset: ArrayLike, minimum: float | None = None, spread: float | None = None
    ) -> DampingParameterization:
        """The parameterization around ``preset`` (2×2 SPD) with the default bounds where not given."""
        matrix = np.asarray(preset, dtype=np.float64)
        eigenvalues = np.linalg.eigvalsh(matrix)
        if matrix.shape != (2, 2) or not np.allclose(matrix, matrix.T) or eigenvalues[0] <= 0:
            raise ValueError(f"preset damping must be a symmetric positive definite 2x2 matrix, got {preset!r}")
        minimum = 0.1 * float(eigenvalues[0]) if minimum is None else float(minimum)
        if not 0.0 < minimum < eigenvalues[0]:
            raise ValueError(
                f"minimum damping must be in (0, {eigenvalues[0]:.6g}) (the preset's λ_min), got {minimum!r}"
            )
        spread = float(np.sqrt(eigenvalues[1])) if spread is None else float(spread)
        if not (np.isfinite(spread) and spread > 0):
            raise ValueError(f"spread must be finite and > 0, got {spread!r}")
        return cls((tuple(matrix[0]), tuple(matrix[1])), minimum, spread)  # type: ignore[arg-type]

    @property
    def base_factor(self) -> NDArray[np.float64]:
        """L₀, the lower Cholesky factor of C₀ − c_min I."""
        return self._base_factor().copy()

    def _base_factor(self) -> NDArray[np.float64]:
        """:attr:`base_factor`, read-only, factored once per (C₀, c_min) (:meth:`matrix` runs at every step)."""
        try:
            return _cholesky_factor(self.preset, self.minimum)
        except TypeError:  # unhashable fields (arrays): factored each time
            return _cholesky_factor.__wrapped__(self.preset, self.minimum)

    @property
    def largest(self) -> float:
        """The bound c_min + (|L₀|₂ + √3 s)² on λ_max(C(a))."""
        return self.minimum + (np.linalg.norm(self.base_factor, 2) + np.sqrt(3.0) * self.spread) ** 2

    def matrix(self, action: ArrayLike) -> NDArray[np.float64]:
        """C(a) for actions (…, 3) (clipped to [−1, 1]), shape (…, 2, 2)."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        factor = np.zeros(a.shape[:-1] + (2, 2))
        factor[..., 0, 0], factor[..., 1, 1], factor[..., 1, 0] = a[..., 0], a[..., 1], a[..., 2]
        factor = self._base_factor() + self.spread * factor
        return self.minimum * np.eye(2) + factor @ np.swapaxes(factor, -1, -2)


@functools.lru_cache(maxsize=64)
def _cholesky_factor(preset: Any, minimum: float) -> NDArray[np.float64]:
    shifted = np.asarray(preset, dtype=np.float64) - minimum * np.eye(2)
    factor = np.linalg.cholesky(shifted).astype(np.float64)
    factor.flags.writeable = False
    return factor


def damping_input(policy, observation: NDArray, damping: NDArray) -> NDArray[np.float64]:
    """u(o, C) = u₀(o) + (C₀ − C)ȳ(o) for a Theorem 1 ``policy`` (an :class:`~baselines.policy.ObservationPolicy`
    with ``output``), observations (N, k) and damping matrices (N, 2, 2): the law with its C replaced."""
    output = policy.output(observation)
    change = policy.gains.damping_matrix - np.asarray(damping, dtype=np.float64)
    return policy.control(observation) + np.einsum("nij,nj->ni", change, output)
