r"""The residual learner's input: :math:`o' = [o,\ a_\mathrm{PBC}(o),\ \phi(o),\ h]`, in one place.

:func:`augment_observation` appends to the env observation :math:`o` the base action, the optional extra features
:math:`\phi` (:data:`FEATURES`; ``"tracking_error"``: the tracking error in the reference frame,
:func:`tracking_error_features`) and the learner memory :math:`h` (:class:`agents.residual.memory.ActionHistory`);
:func:`learner_observation` then applies the frozen ``VecNormalize`` statistics if the learner was trained with
them (:class:`ObservationNormalizer`). :func:`learner_space` is the matching observation space of the training envs.
The PBC always sees the raw observation, and only the paper's columns of it: with ``features="sensors"`` the env's
observation carries the robot's encoder and IMU readings (:data:`SENSORS`, appended by
:mod:`pbc_envs.wrappers`), which :func:`paper_observation` cuts off for the base.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs.sensors import Sensors
from pbc_envs.tasks import STABILIZE_OBS_DIM, TRACK_OBS_DIM

__all__ = [
    "FEATURES",
    "SENSORS",
    "check_features",
    "sensors_for",
    "paper_observation",
    "check_sensed_space",
    "tracking_error_features",
    "ObservationNormalizer",
    "augment_observation",
    "learner_observation",
    "unbounded_extra",
    "learner_space",
]


#: Extra learner features: their names and how many columns each appends (``"sensors"``: none here, the readings are
#: the sensed env's own last columns, :class:`pbc_envs.wrappers.SensedObservation`).
FEATURES = {"none": 0, "tracking_error": 4, "sensors": 0}
#: The sensors of ``features="sensors"``: wheel encoders and the IMU (gyro, period-averaged specific force),
#: noise-free, :mod:`pbc_envs.sensors`.
SENSORS = Sensors()


def check_features(features: str) -> str:
    """``features`` if it is one of :data:`FEATURES`, else a ``ValueError`` naming them."""
    if features not in FEATURES:
        raise ValueError(f"features must be one of {sorted(FEATURES)}, got {features!r}")
    return features


def sensors_for(features: str) -> Sensors | None:
    """The :class:`~pbc_envs.sensors.Sensors` whose readings the env observation must carry for ``features``
    (:data:`SENSORS` for ``"sensors"``, else None)."""
    return SENSORS if check_features(features) == "sensors" else None


def paper_observation(observation: ArrayLike, features: str) -> NDArray:
    """The env's own columns of a (sensed) observation, what the base controller reads: all of them, except the
    last :data:`SENSORS` ``.dim`` with ``features="sensors"``."""
    observation = np.asarray(observation)
    return observation[..., : -SENSORS.dim] if features == "sensors" else observation


def check_sensed_space(space: gym.spaces.Box, features: str) -> None:
    """With ``features="sensors"``, refuse an env observation space without the sensor columns."""
    if features != "sensors":
        return
    widths = (TRACK_OBS_DIM + SENSORS.dim, STABILIZE_OBS_DIM + SENSORS.dim)
    if space.shape is None or len(space.shape) != 1 or space.shape[0] not in widths:
        raise ValueError(
            f"features='sensors' needs an env whose observation carries the sensor readings (width {widths[0]} "
            f"or {widths[1]}: wrap it in pbc_envs.wrappers.SensedObservation / SensedVectorObservation), "
            f"got observation shape {space.shape}"
        )


def tracking_error_features(observation: ArrayLike) -> NDArray[np.float32]:
    r"""The tracking error in the reference frame, read from a ``DiffDriveTrack-v2`` observation (columns 14–17,
    :func:`pbc_envs.tasks.track_features`):

    .. math::

        \phi = [e_x,\ e_y,\ \sin e_\theta,\ \cos e_\theta - 1], \qquad
        \begin{bmatrix} e_x \\ e_y \end{bmatrix} = R(\theta_d)^\top (p - p_d), \quad e_\theta = \theta - \theta_d,

    (zero on the reference). Shape (…, 4), float32.
    """
    obs = np.asarray(observation, dtype=np.float32)
    if obs.shape[-1] < TRACK_OBS_DIM:
        raise ValueError(
            f"tracking_error features need a track observation ({TRACK_OBS_DIM} columns), got {obs.shape[-1]}"
        )
    return obs[..., 14:18] - np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32)


class ObservationNormalizer:
    """Frozen observation normalization of SB3's ``VecNormalize``: clip((o' − μ)/√(σ² + ε), −c, c).

    Args:
        mean: μ, shape (d,). var: σ², shape (d,). clip: c > 0. epsilon: ε ≥ 0.
    """

    def __init__(self, mean: ArrayLike, var: ArrayLike, clip: float = 10.0, epsilon: float = 1e-8) -> None:
        self.mean = np.array(mean, dtype=np.float64)
        self.var = np.array(var, dtype=np.float64)
        if self.mean.shape != self.var.shape or self.mean.ndim != 1:
            raise ValueError(f"mean and var must be 1-D of one shape, got {self.mean.shape}, {self.var.shape}")
        self.clip, self.epsilon = float(clip), float(epsilon)

    @classmethod
    def from_vec_normalize(cls, vec_normalize: Any) -> ObservationNormalizer:
        """A copy of a ``VecNormalize``'s current statistics."""
        rms = vec_normalize.obs_rms
        return cls(rms.mean, rms.var, vec_normalize.clip_obs, vec_normalize.epsilon)

    def __call__(self, observation: NDArray) -> NDArray[np.float32]:
        normalized = np.clip((observation - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip, self.clip)
        return normalized.astype(np.float32)

    def as_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "clip": self.clip, "epsilon": self.epsilon}


def augment_observation(
    observation: NDArray,
    base_action: NDArray,
    include_base_action: bool,
    features: str = "none",
    history: NDArray | None = None,
) -> NDArray[np.float32]:
    """o' = [o, a_PBC(o) (if ``include_base_action``), φ(o) (if ``features`` != "none"), h (if ``history`` is
    given: :meth:`ActionHistory.features`)], float32, for one observation or a batch."""
    raw = observation
    observation = np.asarray(observation, dtype=np.float32)
    parts = [observation]
    if include_base_action:
        parts.append(np.asarray(base_action, dtype=np.float32))
    if features == "tracking_error":
        parts.append(tracking_error_features(raw))
    if history is not None:
        parts.append(history.reshape(observation.shape[:-1] + (-1,)))
    return observation if len(parts) == 1 else np.concatenate(parts, axis=-1)


def learner_observation(
    observation: NDArray,
    base_action: NDArray,
    include_base_action: bool,
    features: str = "none",
    normalizer: ObservationNormalizer | None = None,
    history: NDArray | None = None,
) -> NDArray[np.float32]:
    """What the learner sees: :func:`augment_observation`, then the frozen normalization if given."""
    augmented = augment_observation(observation, base_action, include_base_action, features, history)
    return augmented if normalizer is None else normalizer(augmented)


def unbounded_extra(features: str, history: int) -> int:
    """Learner inputs after the observation and the base action: the features and the memory (unbounded)."""
    return FEATURES[features] + (4 * history + 3 if history else 0)


def learner_space(space: gym.spaces.Box, include_base_action: bool, features: str, history: int = 0) -> gym.spaces.Box:
    """The learner's observation space: the env's ``space``, then the base action in [−1, 1]² (if
    ``include_base_action``) and the unbounded features and memory (:func:`unbounded_extra` columns)."""
    low, high = space.low, space.high
    if include_base_action:
        low, high = np.concatenate([low, -np.ones(2, np.float32)]), np.concatenate([high, np.ones(2, np.float32)])
    extra = np.full(unbounded_extra(features, history), np.inf, np.float32)
    if extra.size:
        low, high = np.concatenate([low, -extra]), np.concatenate([high, extra])
    return gym.spaces.Box(low, high, dtype=np.float32)
