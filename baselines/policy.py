"""A common base for controllers that act from the observation alone, with stable-baselines3's protocol.

``predict(observation, state=None, episode_start=None, deterministic=False) -> (action, state)``
takes one observation (obs_dim,) or a batch (N, obs_dim) and returns normalized actions in [−1, 1]²,
so one evaluation loop serves these controllers and trained SB3 agents alike.
"""

from __future__ import annotations

import abc
import json
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.sampled_data import sampled_data_input
from pbc_envs.dynamics import RobotParams, validate_damping
from pbc_envs.robot_tasks import ACTION_LIMITS
from pbc_envs.validation import positive_pair

__all__ = ["ObservationPolicy", "as_gain_matrix", "PRESETS_FILE", "PRESET_NAMES", "load_presets", "preset_gains"]

#: The tuned gains, written by ``experiments/tune_gains.py`` (Optuna) with how they were found.
PRESETS_FILE = Path(__file__).with_name("presets.json")
#: ``"paper"``: the paper's gains (each gains class's defaults); ``"tuned"``: the Optuna search's.
PRESET_NAMES = ("paper", "tuned")


def load_presets() -> dict[str, Any]:
    """The contents of :data:`PRESETS_FILE`: per law, the tuned gains and the search that found them."""
    return json.loads(PRESETS_FILE.read_text())


def preset_gains(gains_class: type, law: str, name: str) -> Any:
    """Gains of a named preset for ``law`` (a key of :data:`PRESETS_FILE`): ``"paper"`` or ``"tuned"``.

    Raises:
        ValueError: If ``name`` is not a preset name.
    """
    if name not in PRESET_NAMES:
        raise ValueError(f"gains must be a gains instance or one of {PRESET_NAMES}, got {name!r}")
    if name == "paper":
        return gains_class()
    values = load_presets()[law]["gains"]
    return gains_class(**{key: tuple(v) if isinstance(v, list) else v for key, v in values.items()})


def as_gain_matrix(gain: ArrayLike, name: str = "damping_gain") -> NDArray[np.float64]:
    """Return a 2×2 symmetric positive-definite gain from a matrix or its diagonal."""
    matrix = np.asarray(gain, dtype=np.float64)
    if matrix.shape == (2,):
        matrix = np.diag(matrix)
    if matrix.shape != (2, 2) or not np.all(np.isfinite(matrix)):
        raise ValueError(f"{name} must be a finite 2x2 matrix or 2 diagonal entries, got {gain!r}")
    if not np.allclose(matrix, matrix.T) or np.min(np.linalg.eigvalsh(matrix)) <= 0:
        raise ValueError(f"{name} must be symmetric positive definite, got {gain!r}")
    return matrix


class ObservationPolicy(abc.ABC):
    """Maps observations to generalized inputs ``u`` and scales them to the env's normalized action.

    Subclasses name their gains dataclass in ``gains_class`` and implement :meth:`control` (observation batch → u,
    shape (N, 2)) and, where the law has one, :meth:`storage` (observation batch → closed-loop storage Ĥ, shape (N,))
    and :meth:`output` (its passive output ȳ, shape (N, 2); :meth:`passive_output` is the public form).

    Args:
        params: Nominal robot parameters the law assumes (default: the paper's).
        action_limits: Generalized force/torque (N, N·m) that action ±1 means in the env.
        gains: An instance of ``gains_class`` (default: its defaults).
        nominal_damping: R22 diagonal the law compensates (default 0).
        sampled_data: Correct the law where the next sample's storage would rise (:mod:`baselines.sampled_data`);
            needs ``dt`` (``for_env`` passes the env's) and a law with :meth:`advance`.
        dt: Control period (s) of the sampled-data prediction. substeps: RK4 steps per period (the env's).
    """

    gains_class: ClassVar[type]
    #: Key of the law's entry in :data:`PRESETS_FILE`.
    preset_key: ClassVar[str]
    #: Width of the observations the law reads (checked by ``predict`` and ``storage_function``; a class constant,
    #: or set per instance where the env's arguments change it).
    observation_dim: int

    def __init__(
        self,
        params: RobotParams | None = None,
        action_limits: ArrayLike = ACTION_LIMITS,
        gains: Any = None,
        nominal_damping: ArrayLike = 0.0,
        *,
        sampled_data: bool = False,
        dt: float | None = None,
        substeps: int = 1,
    ) -> None:
        self.params = params if params is not None else RobotParams()
        if not isinstance(self.params, RobotParams):
            raise TypeError(f"params must be a RobotParams, got {type(self.params).__name__}")
        self.action_limits = np.asarray(positive_pair(action_limits, "action_limits", "N, N·m"))
        self.nominal_damping = validate_damping(nominal_damping)
        self.gains = gains if gains is not None else self.gains_class()
        if not isinstance(self.gains, self.gains_class):
            raise TypeError(f"gains must be a {self.gains_class.__name__}, got {type(self.gains).__name__}")
        self.sampled_data = bool(sampled_data)
        if self.sampled_data:
            if type(self).advance is ObservationPolicy.advance:
                raise ValueError(
                    f"sampled_data=True needs a law with a storage prediction; {type(self).__name__} has none"
                )
            if dt is None or not (np.isfinite(dt) and dt > 0):
                raise ValueError(
                    f"sampled_data=True needs the control period dt > 0 (s), got {dt!r}; "
                    "for_env(env, sampled_data=True) passes the env's"
                )
            if int(substeps) != substeps or substeps < 1:
                raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.dt = None if dt is None else float(dt)
        self.substeps = int(substeps)
        #: Rows of the last sampled-data call where no candidate kept the next storage from rising.
        self.last_infeasible: NDArray[np.bool_] | None = None

    @classmethod
    def preset(cls, name: str) -> Any:
        """The gains of preset ``name``: ``"paper"`` (the paper's) or ``"tuned"`` (``experiments/tune_gains.py``)."""
        return preset_gains(cls.gains_class, cls.preset_key, name)

    @classmethod
    def for_env(cls, env: Any, gains: Any = None, **options: Any):
        """Build from an env: its nominal parameters, action limits and assumed damping.

        ``gains``: a ``gains_class`` instance, a preset name (``"paper"``, the default, or ``"tuned"``) or None.
        ``sampled_data=True``: the sampled-data form of the law at the env's ``dt`` and ``substeps``.
        """
        base = env.unwrapped
        if isinstance(gains, str):
            gains = cls.preset(gains)
        if options.get("sampled_data"):
            options.setdefault("dt", base.dt)
            options.setdefault("substeps", getattr(base, "substeps", 1))
        return cls(base.nominal_params, base.action_limits, gains, base.nominal_damping, **options)

    @abc.abstractmethod
    def control(self, observation: NDArray) -> NDArray[np.float64]:
        """Generalized force and torque u (N, N·m) for a batch of observations, shape (N, 2)."""

    def storage(self, observation: NDArray) -> NDArray[np.float64]:
        """Closed-loop storage function Ĥ for a batch of observations, shape (N,)."""
        raise NotImplementedError(f"{type(self).__name__} has no storage function")

    def output(self, observation: NDArray) -> NDArray[np.float64]:
        """Passive output ȳ = ν + M^{-1/2}γ of the storage Ĥ for a batch of observations, shape (N, 2).

        The law's input makes dĤ/dt = −ȳᵀCȳ + ȳᵀΔu for any extra input Δu (continuous time, nominal model).
        """
        raise NotImplementedError(f"{type(self).__name__} has no passive output")

    def advance(self, observation: NDArray, inputs: NDArray) -> NDArray[np.float64]:
        """The next observation batch (float64) predicted under the nominal model with ``inputs`` u (N, 2) held for
        ``dt`` (:mod:`baselines.sampled_data`); laws with a storage implement it."""
        raise NotImplementedError(f"{type(self).__name__} has no storage prediction")

    def _as_batch(self, observation: ArrayLike) -> tuple[NDArray[np.float64], bool]:
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.observation_dim:
            raise ValueError(
                f"{type(self).__name__} expects observations of shape ({self.observation_dim},) or "
                f"(N, {self.observation_dim}), got shape {obs.shape}"
            )
        single = obs.ndim == 1
        return (obs[None] if single else obs), single

    def predict(
        self,
        observation: ArrayLike,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[NDArray[np.float32], Any]:
        """Normalized action clip(u / action_limits, −1, 1) (float32); the law is deterministic either way (with
        ``sampled_data``, u is :func:`baselines.sampled_data.sampled_data_input`)."""
        obs, single = self._as_batch(observation)
        inputs = sampled_data_input(self, obs) if self.sampled_data else self.control(obs)
        action = np.clip(inputs / self.action_limits, -1.0, 1.0).astype(np.float32)
        return (action[0] if single else action), state

    def storage_function(self, observation: ArrayLike) -> float | NDArray[np.float64]:
        """Ĥ at one observation (float) or at each row of a batch (array)."""
        obs, single = self._as_batch(observation)
        values = self.storage(obs)
        return float(values[0]) if single else values

    def passive_output(self, observation: ArrayLike) -> NDArray[np.float64]:
        """ȳ at one observation (shape (2,)) or at each row of a batch (shape (N, 2)); see :meth:`output`."""
        obs, single = self._as_batch(observation)
        values = self.output(obs)
        return values[0] if single else values
