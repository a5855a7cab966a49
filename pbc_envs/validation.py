"""Argument checks shared by every env (single, vector, formation), the plant parameters and the perturbations.

Each check raises ``TypeError`` for a value of the wrong kind (a string, a bool, a complex number, ``None``, an
object array) and ``ValueError`` for a value of the right kind outside its range or shape; the message always
names the argument and states what is allowed. The range limits below are the physical bounds the envs accept
(see :class:`pbc_envs.robot_tasks.RobotTaskConfig`): they keep every observation, reward and ``info`` entry finite
and every call's work bounded.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Control period dt (s): 0.1 ms up to 1 s.
DT_RANGE = (1e-4, 1.0)
#: RK4 substeps per control period.
MAX_SUBSTEPS = 1000
#: Half-width of the arena (m): 1 mm up to 1000 km (observation bounds stay far inside float32).
ARENA_SIZE_RANGE = (1e-3, 1e6)
#: Largest speed bound |v| (m/s) and |ω| (rad/s).
MAX_VELOCITY_LIMIT = 1e6
#: Largest reward weight (heading_weight, effort_weight) and cost bound b (reward −b tanh(c/b)).
MAX_REWARD_WEIGHT = 1e6
MAX_COST_BOUND = 1e12
#: Largest time-phase frequency w (rad/s) of the stabilization observation: w·t stays finite over any episode.
MAX_PHASE_FREQUENCY = 1e6
#: Largest sensor-noise std (in observation units).
MAX_NOISE_STD = 1e6
#: Largest control delay (steps).
MAX_CONTROL_DELAY = 10_000
#: Largest episode length in steps (``episode_seconds / dt``, formation ``max_cycles``, vector ``max_episode_steps``).
MAX_EPISODE_STEPS = 10**7
#: Largest number of robots of a native vector env and of followers of the formation env.
MAX_ROBOTS = 100_000


class ArgumentTypeError(TypeError, ValueError):
    """An argument of the wrong type (a string, a bool, a complex number, ``None``, an object).

    A ``TypeError``, and also a ``ValueError`` so that code written against the envs' earlier behaviour (which
    refused these with ``ValueError``) keeps catching it.
    """


def _kind(value: Any) -> str:
    return type(value).__name__


def real_number(value: Any, name: str, unit: str = "") -> float:
    """``value`` as a float if it is a real number (int, float, NumPy scalar, 0-d array), else ``TypeError``.

    Bools, strings, complex numbers and ``None`` are refused; NaN and inf pass (range checks refuse them).
    """
    unit_text = f" ({unit})" if unit else ""
    if isinstance(value, (bool, np.bool_)):
        raise ArgumentTypeError(f"{name} must be a real number{unit_text}, got the bool {value!r}")
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        return float(value)
    if not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name} must be a real number{unit_text}, got {_kind(value)} {value!r}")
    try:
        return float(value)
    except OverflowError as error:  # an int beyond the float range
        raise ValueError(f"{name} must be a finite number{unit_text}, got {value!r}") from error


def real_array(value: Any, name: str, expected: str = "") -> NDArray[np.float64]:
    """``value`` as a float64 array if it holds real numbers (ints or floats), else ``TypeError``.

    Bool, complex, string and object arrays are refused; a ragged sequence raises ``ValueError``. ``expected``
    (e.g. ``"shape (2,)"``) is added to the messages.
    """
    suffix = f" with {expected}" if expected else ""
    if value is None or isinstance(value, (str, bytes, bool, np.bool_, dict, set)):
        raise ArgumentTypeError(f"{name} must be numeric (real numbers){suffix}, got {_kind(value)} {value!r}")
    try:
        array = np.asarray(value)
    except ValueError as error:  # ragged nesting
        raise ValueError(f"{name} must be numeric (real numbers){suffix}, got {value!r}") from error
    except (TypeError, OverflowError) as error:
        message = f"{name} must be numeric (real numbers){suffix}, got {_kind(value)} {value!r}"
        raise ArgumentTypeError(message) from error
    if array.dtype.kind not in "iuf":
        kinds = {"b": "bool", "c": "complex", "U": "str", "S": "bytes", "O": "object"}
        kind = kinds.get(array.dtype.kind, str(array.dtype))
        raise ArgumentTypeError(f"{name} must be numeric (real numbers){suffix}, got a {kind} value {value!r}")
    return array.astype(np.float64, copy=False)


def check_positive(
    value: float, name: str, unit: str, allow_inf: bool = False, maximum: float | None = None, minimum: float = 0.0
) -> float:
    """``value`` as float if it is > ``minimum`` (default 0; at least ``minimum`` when that is > 0), at most
    ``maximum`` and finite (unless ``allow_inf``); else ``ValueError`` (``TypeError`` for a non-number)."""
    number = real_number(value, name, unit)
    if minimum > 0.0:
        ok_low, low_text = number >= minimum, f">= {minimum:g}"
    else:
        ok_low, low_text = number > 0.0, "> 0"
    if maximum is None:
        range_text = low_text
    else:
        range_text = f"in [{minimum:g}, {maximum:g}]" if minimum > 0.0 else f"in (0, {maximum:g}]"
    if math.isnan(number) or not ok_low or (math.isinf(number) and not allow_inf):
        raise ValueError(f"{name} must be a finite number {range_text} ({unit}), got {value!r}")
    if maximum is not None and number > maximum:
        raise ValueError(f"{name} must be a finite number {range_text} ({unit}), got {value!r}")
    return number


def check_non_negative(value: float, name: str, unit: str, maximum: float | None = None) -> float:
    """``value`` as float if it is finite, >= 0 and at most ``maximum``; else ``ValueError`` (``TypeError`` for a
    non-number)."""
    number = real_number(value, name, unit)
    range_text = ">= 0" if maximum is None else f"in [0, {maximum:g}]"
    if not (math.isfinite(number) and number >= 0.0) or (maximum is not None and number > maximum):
        raise ValueError(f"{name} must be a finite number {range_text} ({unit}), got {value!r}")
    return number


def check_integer(value: Any, name: str, minimum: int, maximum: int, unit: str = "") -> int:
    """``value`` as int if it is an integer (a Python or NumPy int, or an integral float) in [minimum, maximum]."""
    unit_text = f" ({unit})" if unit else ""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(
            f"{name} must be an integer in [{minimum}, {maximum}]{unit_text}, got {_kind(value)} {value!r}"
        )
    if isinstance(value, numbers.Integral):
        integer = int(value)
    else:
        number = float(value)
        if not (math.isfinite(number) and number.is_integer()):
            raise ValueError(f"{name} must be an integer in [{minimum}, {maximum}]{unit_text}, got {value!r}")
        integer = int(number)
    if not minimum <= integer <= maximum:
        raise ValueError(f"{name} must be an integer in [{minimum}, {maximum}]{unit_text}, got {value!r}")
    return integer


def check_integration(dt: Any, substeps: Any) -> None:
    """The step of the reference integrators (:func:`pbc_envs.dynamics.rk4_step`, its slipping twin): a finite
    ``dt`` > 0 (s) and an integer number of RK4 ``substeps`` ≥ 1."""
    if not dt > 0.0 or not math.isfinite(dt):
        raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")


def reset_options(options: Any, allowed: tuple[str, ...], ignored: tuple[str, ...] = ()) -> dict[str, Any]:
    """``options`` of a ``reset`` as a dict: ``None`` is ``{}``; a non-mapping raises ``TypeError``; a key outside
    ``allowed`` (and ``ignored``, accepted and dropped) raises ``ValueError`` listing the allowed keys."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ArgumentTypeError(
            f"options must be a dict (or None) with keys among {list(allowed)}, got {_kind(options)} {options!r}"
        )
    unknown = [key for key in options if key not in allowed and key not in ignored]
    if unknown:
        quoted = " and ".join(repr(key) for key in allowed)
        raise ValueError(f"reset options may contain only {quoted}, got unknown keys {sorted(map(repr, unknown))}")
    return {key: value for key, value in options.items() if key in allowed}


def check_seed(seed: Any, name: str = "seed") -> int | None:
    """``seed`` as an int >= 0 or None (as Gymnasium requires), else ``TypeError``/``ValueError`` naming it."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral):
        raise ArgumentTypeError(f"{name} must be an integer >= 0 or None, got {_kind(seed)} {seed!r}")
    if seed < 0:
        raise ValueError(f"{name} must be an integer >= 0 or None, got {seed!r}")
    return int(seed)


#: Action dtypes of the fast path of :func:`validate_action` (every other input takes the general path).
_FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def validate_action(action: ArrayLike, batch_shape: tuple[int, ...] = (), name: str = "action") -> NDArray[np.float64]:
    """Check an action (or a batch) is real, finite, with shape ``batch_shape + (2,)``; clip it to [−1, 1].

    ``TypeError`` for strings, bools, complex numbers or objects; ``ValueError`` for a wrong shape or NaN/inf.
    """
    if not batch_shape and type(action) is np.ndarray and action.shape == (2,) and action.dtype in _FLOAT_DTYPES:
        # the single env's hot path: one float action, checked and clipped without array temporaries
        first, second = float(action[0]), float(action[1])
        if math.isfinite(first) and math.isfinite(second):
            return np.array((min(max(first, -1.0), 1.0), min(max(second, -1.0), 1.0)))
    expected = batch_shape + (2,)
    array = real_array(action, name, f"shape {expected}")
    if array.shape != expected:
        raise ValueError(f"{name} must have shape {expected}, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite (no NaN or inf), got {array!r}")
    return np.minimum(np.maximum(array, -1.0), 1.0)  # = np.clip on finite values, with less call overhead


def validate_state(
    state: ArrayLike,
    name: str = "state",
    arena_size: float = math.inf,
    velocity_limits: Sequence[float] | None = None,
    max_heading: float = math.inf,
) -> NDArray[np.float64]:
    """Check a user-given initial state ``[x, y, θ, v, ω]``: shape (5,), real, finite, inside the arena,
    ``|θ| <= max_heading`` and, with ``velocity_limits``, ``|v| <= v_max`` and ``|ω| <= ω_max``."""
    array = real_array(state, name, "shape (5,) = [x, y, theta, v, omega]")
    if array.shape != (5,):
        raise ValueError(f"{name} must have shape (5,) = [x, y, theta, v, omega], got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array!r}")
    if np.max(np.abs(array[:2])) > arena_size:
        raise ValueError(f"{name} position must lie in the arena |x|, |y| <= {arena_size}, got {array[:2]!r}")
    if abs(array[2]) > max_heading:
        raise ValueError(f"{name} heading must satisfy |theta| <= {max_heading:g} rad, got {array[2]!r}")
    if velocity_limits is not None and (abs(array[3]) > velocity_limits[0] or abs(array[4]) > velocity_limits[1]):
        raise ValueError(
            f"{name} velocities must satisfy |v| <= {velocity_limits[0]:g} m/s and |omega| <= "
            f"{velocity_limits[1]:g} rad/s (velocity_limits), got {array[3:]!r}"
        )
    return array


def positive_pair(value: ArrayLike, name: str, unit: str, maximum: float | None = None) -> tuple[float, float]:
    """Validate a pair of finite positive numbers (a scalar applies to both), each at most ``maximum``, and return
    it as floats."""
    array = real_array(value, name, f"a number or two numbers > 0 ({unit})")
    if array.shape not in ((), (2,)):
        raise ValueError(f"{name} must be a number or two numbers > 0 ({unit}), got shape {array.shape}")
    array = np.broadcast_to(array, (2,))
    bound = "> 0" if maximum is None else f"in (0, {maximum:g}]"
    if not np.all(np.isfinite(array)) or np.any(array <= 0.0) or (maximum is not None and np.any(array > maximum)):
        raise ValueError(f"{name} must be two finite numbers {bound} ({unit}), got {value!r}")
    return float(array[0]), float(array[1])
