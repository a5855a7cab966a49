r"""Model mismatch and measurement imperfections of the robot envs, as small pure pieces.

The envs (single-robot, vector and formation) take these as keyword arguments through
:class:`pbc_envs.robot_tasks.RobotTaskConfig`; the controllers never see them (they use ``nominal_params`` and
assume no damping), so each one is a mismatch between the plant and the model a controller was designed on.

* **Parameter error** — ``params`` (the plant) differ from ``nominal_params`` (what a controller assumes).
* **Unmodelled damping** — ``damping`` = diag(R₂₂) ≥ 0 (:func:`pbc_envs.dynamics.validate_damping`).
* **Actuator saturation** — ``action_limits``: the generalized force/torque at action ±1.
* **Sensor noise** — ``observation_noise``: the observation is :math:`o + \sigma \odot \varepsilon`,
  :math:`\varepsilon \sim \mathcal N(0, I)` drawn from the env's ``np_random`` at every reset and step, then
  clipped to the observation space. ``σ`` is a scalar (every component) or one std per component
  (:func:`robot_sensor_noise` builds one that touches only the robot's own measurements). Rewards, ``info`` and
  termination use the true state.
* **Control delay** — ``control_delay`` = k ≥ 0 steps: the action applied during step n is the one commanded at
  step n − k (zeros for the first k steps of an episode). The effort term of the reward uses the commanded action.
  A pair ``(k_min, k_max)`` draws k ~ U{k_min, …, k_max} per episode (per robot), after the plant.
* **Domain randomization** — ``randomization``: a mapping from ``"m"``, ``"I"``, ``"J"``, ``"d"`` and
  ``"damping"`` (and, with traction or motors, ``"mu"``, ``"stiffness"``, ``"time_constant"``, ``"rate_limit"``)
  to a multiplicative range ``(low, high)``, ``0 < low ≤ high``. At every reset the plant uses
  ``params.<name> · U(low, high)`` (and ``damping · U(low, high)``, one factor for both channels), drawn from
  ``np_random`` after the initial state, in the order of :data:`RANDOMIZABLE` (so a given seed starts from the
  same state with or without randomization). ``nominal_params`` are never randomized.

With every option at its default nothing is drawn from ``np_random`` and the envs behave exactly as without them.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs import tasks, validation
from pbc_envs.dynamics import RobotParams

__all__ = [
    "RANDOMIZABLE",
    "validate_noise_std",
    "broadcast_noise_std",
    "robot_sensor_noise",
    "add_observation_noise",
    "validate_delay",
    "ActionDelay",
    "validate_randomization",
    "check_randomized_plants",
    "sample_plant",
    "sample_drivetrain",
    "PLANT_RANDOMIZABLE",
    "DRIVETRAIN_RANDOMIZABLE",
]

#: Quantities :func:`sample_plant` can randomize, in the order their factors are drawn.
PLANT_RANDOMIZABLE = ("m", "I", "J", "d", "damping")
#: Fields of the traction (:class:`pbc_envs.traction.Traction`) and motors (:class:`pbc_envs.actuator.Actuator`)
#: that :func:`sample_drivetrain` can randomize, drawn after the plant's (so a seed's plant is the same with them).
DRIVETRAIN_RANDOMIZABLE = ("mu", "stiffness", "time_constant", "rate_limit")
#: Every randomizable quantity, in the order their factors are drawn.
RANDOMIZABLE = PLANT_RANDOMIZABLE + DRIVETRAIN_RANDOMIZABLE


def validate_noise_std(std: ArrayLike) -> NDArray[np.float64]:
    """Return the sensor-noise std as a float array (shape () or (k,)), checking it is finite and ≥ 0."""
    array = np.array(validation.real_array(std, "observation_noise", "a std >= 0 or a 1-D array of them"))
    if (
        array.ndim > 1
        or not np.all(np.isfinite(array))
        or np.any(array < 0.0)
        or np.any(array > validation.MAX_NOISE_STD)
    ):
        raise ValueError(
            f"observation_noise must be a finite std in [0, {validation.MAX_NOISE_STD:g}] or a 1-D array of them, "
            f"got {std!r}"
        )
    return array


def broadcast_noise_std(std: ArrayLike, obs_dim: int) -> NDArray[np.float64]:
    """The per-component std, shape (obs_dim,); a scalar applies to every component."""
    array = validate_noise_std(std)
    if array.ndim == 1 and array.shape != (obs_dim,):
        raise ValueError(
            f"observation_noise must be a scalar or have one std per observation component ({obs_dim}), "
            f"got shape {array.shape}"
        )
    return np.broadcast_to(array, (obs_dim,)).copy()


def robot_sensor_noise(
    obs_dim: int, position: float = 0.0, heading: float = 0.0, velocity: float = 0.0
) -> NDArray[np.float64]:
    """A per-component std that perturbs only the robot's own measurements ``[x, y, cos θ, sin θ, v, ω]``.

    Both single-robot tasks start their observation with these six components; the time phase and the reference
    are known exactly to the controller and get no noise. The track observation's error columns
    ``[e_x, e_y, sin e_θ, cos e_θ, v − v_d, ω − ω_d]`` derive from the robot's measurements and get the same stds.

    Args:
        obs_dim: Observation length of the task (8 stabilize, 20 track).
        position: Std of x and y (m).
        heading: Std of cos θ and sin θ (≈ rad at small angles).
        velocity: Std of v (m/s) and ω (rad/s).
    """
    if obs_dim < 6:
        raise ValueError(f"obs_dim must be >= 6 (the robot's own measurements), got {obs_dim}")
    std = np.zeros(obs_dim)
    own = [position, position, heading, heading, velocity, velocity]
    std[:6] = own
    if obs_dim == tasks.TRACK_OBS_DIM:  # the track errors (columns 14-19) are measured with the robot's sensors too
        std[14:20] = own
    return broadcast_noise_std(std, obs_dim)


def add_observation_noise(
    rngs: Sequence[np.random.Generator], observations: NDArray[np.float32], std: NDArray[np.float64]
) -> NDArray[np.float32]:
    """``observations + std ⊙ N(0, I)`` (float32) for a batch (N, obs_dim), row i's noise drawn from ``rngs[i]``
    (each robot its own stream, so a row's noise does not depend on the batch); draws nothing and returns the input
    when ``std`` is all zero."""
    if not np.any(std):
        return observations
    if len(rngs) != len(observations):
        raise ValueError(f"add_observation_noise needs one generator per row, got {len(rngs)} for {len(observations)}")
    draws = np.stack([rng.standard_normal(observations.shape[1:]) for rng in rngs])
    return (observations + std * draws).astype(np.float32)


_DELAY_TEXT = f"an integer in [0, {validation.MAX_CONTROL_DELAY}] or a pair (k_min, k_max) of them (control steps)"


def _delay_steps(value: Any, delay: Any) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise validation.ArgumentTypeError(f"control_delay must be {_DELAY_TEXT}, got {delay!r}")
    if not 0 <= value <= validation.MAX_CONTROL_DELAY:
        raise ValueError(f"control_delay must be {_DELAY_TEXT}, got {delay!r}")
    return int(value)


def validate_delay(delay: Any) -> int | tuple[int, int]:
    """Return the control delay: an int in [0, 10000] (steps), or a range ``(k_min, k_max)`` drawn per episode."""
    if isinstance(delay, (tuple, list)):
        if len(delay) != 2:
            raise ValueError(f"control_delay range must be a pair (k_min, k_max), got {delay!r}")
        low, high = _delay_steps(delay[0], delay), _delay_steps(delay[1], delay)
        if low > high:
            raise ValueError(f"control_delay range must satisfy k_min <= k_max, got {delay!r}")
        return (low, high) if low < high else low
    return _delay_steps(delay, delay)


def delay_bounds(delay: int | tuple[int, int]) -> tuple[int, int]:
    """``(k_min, k_max)`` of a validated control delay (equal for a fixed one)."""
    return delay if isinstance(delay, tuple) else (delay, delay)


def sample_delays(rng: np.random.Generator, delay: int | tuple[int, int]) -> int:
    """The delay of one episode: the fixed one (nothing drawn) or k ~ U{k_min, …, k_max} from ``rng``."""
    if not isinstance(delay, tuple):
        return delay
    return int(rng.integers(delay[0], delay[1] + 1))


class ActionDelay:
    """The last ``max_delay`` commanded actions: :meth:`push` returns, per row, the one commanded ``delay`` pushes
    earlier (zeros before the episode's first action).

    Args:
        delay: A validated control delay (:func:`validate_delay`): fixed, or a range whose draws
            :meth:`set_delays` sets per episode (and per row of a batch).
        action_shape: Shape of one (possibly batched) action.
    """

    def __init__(self, delay: int | tuple[int, int], action_shape: tuple[int, ...]) -> None:
        low, self.max_delay = delay_bounds(validate_delay(delay))
        self.action_shape = tuple(action_shape)
        batch = self.action_shape[:-1]
        #: The delay of each row (steps), shape ``action_shape[:-1]``.
        self.delays = np.full(batch, low, dtype=np.int64)
        self._fixed = low == self.max_delay
        self._queue: deque[NDArray[np.float64]] = deque()
        self.reset()

    def set_delays(self, delays: ArrayLike, mask: NDArray[np.bool_] | None = None) -> None:
        """Set the delay of every row (or of the rows where ``mask`` is true) for the new episode."""
        if mask is None:
            self.delays[...] = delays
        else:
            self.delays[mask] = delays

    def reset(self, mask: NDArray[np.bool_] | None = None) -> None:
        """Refill with zeros; with ``mask`` (batched actions), only the rows where ``mask`` is true."""
        if mask is None:
            self._queue = deque(np.zeros(self.action_shape) for _ in range(self.max_delay))
        else:
            for queued in self._queue:
                queued[mask] = 0.0

    def push(self, action: NDArray[np.float64]) -> NDArray[np.float64]:
        """Enqueue the commanded action and return the one to apply now."""
        if self.max_delay == 0:
            return action
        self._queue.append(np.array(action, dtype=np.float64))
        if self._fixed:
            return self._queue.popleft()
        # queue[j] was commanded max_delay - j pushes ago (queue[-1] now): row r applies queue[max_delay - k_r]
        stacked = np.stack(self._queue)
        applied = np.take_along_axis(stacked, (self.max_delay - self.delays)[None, ..., None], axis=0)[0]
        self._queue.popleft()
        return applied


def validate_randomization(ranges: Mapping[str, Any] | None) -> dict[str, tuple[float, float]]:
    """Return the randomization ranges as ``{name: (low, high)}`` with ``0 < low <= high`` finite.

    ``None`` or an empty mapping means no randomization. Unknown names raise ``ValueError`` listing the allowed ones.
    """
    if ranges is None:
        return {}
    if not isinstance(ranges, Mapping):
        raise validation.ArgumentTypeError(
            f"randomization must be a mapping {{name: (low, high)}} or None, got {ranges!r}"
        )
    unknown = set(ranges) - set(RANDOMIZABLE)
    if unknown:
        raise ValueError(f"randomization keys must be among {list(RANDOMIZABLE)}, got unknown {sorted(unknown)}")
    validated = {}
    for name in RANDOMIZABLE:
        if name not in ranges:
            continue
        pair = validation.real_array(ranges[name], f"randomization[{name!r}]", "a pair (low, high)")
        if pair.shape != (2,):
            raise ValueError(f"randomization[{name!r}] must be a pair (low, high), got {ranges[name]!r}")
        low, high = float(pair[0]), float(pair[1])
        if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low <= high):
            raise ValueError(
                f"randomization[{name!r}] must satisfy 0 < low <= high (finite factors), got {ranges[name]!r}"
            )
        validated[name] = (low, high)
    return validated


def check_randomized_plants(
    params: RobotParams, damping: NDArray[np.float64], ranges: Mapping[str, tuple[float, float]]
) -> None:
    """Refuse ranges under which a sampled plant could leave :data:`pbc_envs.dynamics.PARAM_RANGES` (raised at
    construction, naming ``randomization``, instead of at some later reset)."""
    for name, (low, high) in ranges.items():
        if name not in PLANT_RANDOMIZABLE or name == "damping":
            continue  # any finite damping >= 0 is a valid plant; the drivetrain's are checked by its owner
        for factor in (low, high):
            try:
                dataclasses.replace(params, **{name: getattr(params, name) * factor})
            except ValueError as error:
                raise ValueError(
                    f"randomization[{name!r}] = {(low, high)!r} can sample params.{name} = "
                    f"{getattr(params, name)!r} * {factor!r} outside its range: {error}"
                ) from None


def sample_plant(
    rng: np.random.Generator,
    params: RobotParams,
    damping: NDArray[np.float64],
    ranges: Mapping[str, tuple[float, float]],
    size: int | None = None,
) -> tuple[RobotParams, NDArray[np.float64]]:
    """Draw one plant (``size=None``) or ``size`` plants of randomized parameters and damping.

    Returns ``(params, damping)``: with ``size`` the randomized fields of ``params`` are arrays of shape (size,)
    (the dynamics broadcast them over the batch) and ``damping`` has shape (size, 2). Without ranges the inputs
    are returned unchanged and nothing is drawn.
    """
    if not ranges:
        return params, damping if size is None else np.broadcast_to(damping, (size, 2)).copy()
    factors = {name: rng.uniform(*ranges[name], size=size) for name in PLANT_RANDOMIZABLE if name in ranges}
    if not factors:
        return params, damping if size is None else np.broadcast_to(damping, (size, 2)).copy()
    damping_factor = factors.pop("damping", 1.0)
    sampled = dataclasses.replace(params, **{name: getattr(params, name) * f for name, f in factors.items()})
    scaled_damping = np.asarray(damping_factor, dtype=np.float64)[..., None] * damping
    if size is not None:
        scaled_damping = np.broadcast_to(scaled_damping, (size, 2)).copy()
    return sampled, scaled_damping


def sample_drivetrain(
    rng: np.random.Generator, traction: Any, actuator: Any, ranges: Mapping[str, tuple[float, float]]
):
    """Draw one episode's traction and motors: each field of :data:`DRIVETRAIN_RANDOMIZABLE` in ``ranges`` times
    ``U(low, high)``, in that order; returns ``(traction, actuator)`` (unchanged, nothing drawn, without ranges)."""
    factors = {name: rng.uniform(*ranges[name]) for name in DRIVETRAIN_RANDOMIZABLE if name in ranges}
    fields: dict[str, float]
    if traction is not None:
        fields = {name: getattr(traction, name) * factors[name] for name in ("mu", "stiffness") if name in factors}
        traction = dataclasses.replace(traction, **fields) if fields else traction
    if actuator is not None:
        fields = {
            name: getattr(actuator, name) * factors[name] for name in ("time_constant", "rate_limit") if name in factors
        }
        actuator = dataclasses.replace(actuator, **fields) if fields else actuator
    return traction, actuator
