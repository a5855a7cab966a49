r"""What a real differential-drive robot measures: wheel encoders and an IMU, as pure batched functions (opt-in).

The envs' observation is the paper's (the pose, the body velocities ν = (v, ω) and the reference); a robot does not
measure its slip. It does measure two things that see it, and this module computes them from the plant state
``info["state"]`` (:mod:`pbc_envs.traction` documents its layout; widths 5 and 7 have no slip, 8 and 10 carry
``[s, σ_L, σ_R]`` at columns 5–7). Every function takes states with a leading batch axis (any ``(..., n)``) and
broadcasts its plant arguments, as :mod:`pbc_envs.dynamics` does.

**Wheel encoders** measure each wheel's rim speed r φ̇ (m/s), the contact point's ground speed plus the wheel's
longitudinal slip (:func:`pbc_envs.traction.rim_speeds`):

.. math::

    e_i = r\dot\varphi_i = w_i + \sigma_i, \qquad w_{L,R} = v \mp \tfrac{l}{2}\,\omega ,

so without slip (``traction=None``, or μ and c large) they read w_i exactly, and a spinning wheel reads σ_i more
than the ground moves under it.

**An IMU at the mass centre** (d ahead of the axle, where the state's (x, y) is) reads the gyro's yaw rate ω (rad/s)
and the accelerometer's specific force in the body frame (m/s²). The plane is horizontal, so gravity is along the
sensor's z axis and drops out of the planar components: the planar specific force is the mass centre's
acceleration. Its world velocity is, with the traction module's kinematics (body-frame velocity (v, s + d ω) with
traction, (v, d ω) without),

.. math::

    \dot p = R(\theta) \begin{bmatrix} v \\ s + d\,\omega \end{bmatrix}, \qquad
    R(\theta)^\top \ddot p = \begin{bmatrix} \dot v - \omega (s + d\omega) \\ \dot s + d\dot\omega + \omega v
    \end{bmatrix},

and a sampled IMU reports the average over its sample period (the control period Δt here):

.. math::

    \bar a_k = R(\theta_k)^\top\, \frac{\dot p_k - \dot p_{k-1}}{\Delta t}
    \;\longrightarrow\; R(\theta_k)^\top \ddot p(t_k) \quad (\Delta t \to 0),

the change of the world velocity over the last period, rotated into the body frame at its end. It is the period
average (exact for the velocity change, first-order in Δt for the rotation), not the instantaneous acceleration:
on a steady circle (v, ω, s constant) it is exactly
:math:`\bar a = \bigl((v (1 - \cos\omega\Delta t) - L \sin\omega\Delta t)/\Delta t,\;
(v \sin\omega\Delta t + L (1 - \cos\omega\Delta t))/\Delta t\bigr)` with L = s + d ω, whose lateral entry tends to
the centripetal v ω (tested). After a reset there is no previous sample: the first reading is 0.

**Ranges and noise.** :class:`Sensors` chooses the blocks and each sensor's range (readings saturate there, as a
real sensor's do, which keeps the observation space bounded) and its white Gaussian noise (std in the reading's
unit; 0 is noise-free). Layout of a reading: ``[e_L, e_R]`` (encoders, m/s), then ``[ω, a_x, a_y]`` (IMU: rad/s,
m/s², m/s²; a_x forward, a_y to the robot's left) — :meth:`Sensors.columns`. The wrappers that append it to an
env's observation are :mod:`pbc_envs.wrappers`.

Example:
    >>> import numpy as np
    >>> from pbc_envs import sensors
    >>> state = np.array([[0.0, 0.0, 0.0, 1.0, 0.5]])  # no slip: v = 1 m/s, ω = 0.5 rad/s
    >>> sensors.wheel_encoders(state, track=1.2)
    array([[0.7, 1.3]])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbc_envs import dynamics, validation
from pbc_envs.traction import SLIP_STATE_DIM, rim_speeds

__all__ = [
    "Sensors",
    "SENSOR_RANGES",
    "STANDARD_GRAVITY",
    "slip_components",
    "mass_centre_velocity",
    "wheel_encoders",
    "gyro",
    "specific_force",
    "readings",
]

#: g₀ (m/s²), the unit of an accelerometer's range (``±16 g``).
STANDARD_GRAVITY = 9.80665

#: Accepted range and unit of each numeric :class:`Sensors` field.
SENSOR_RANGES = {
    "encoder_noise": ((0.0, validation.MAX_NOISE_STD), "m/s"),
    "gyro_noise": ((0.0, validation.MAX_NOISE_STD), "rad/s"),
    "accelerometer_noise": ((0.0, validation.MAX_NOISE_STD), "m/s²"),
    "encoder_range": ((1e-3, 1e6), "m/s"),
    "gyro_range": ((1e-3, 1e6), "rad/s"),
    "accelerometer_range": ((1e-3, 1e6), "m/s²"),
}

#: Plant-state widths whose columns 5–7 are the slip ``[s, σ_L, σ_R]`` (traction, with or without motors).
_SLIP_WIDTHS = (SLIP_STATE_DIM, SLIP_STATE_DIM + 2)
_NO_SLIP_WIDTHS = (dynamics.STATE_DIM, dynamics.STATE_DIM + 2)


@dataclass(frozen=True)
class Sensors:
    """Which sensors a learner gets, their ranges and their noise (see the module docstring for the physics).

    Attributes:
        encoders: Append the two wheel encoders' rim speeds ``[e_L, e_R]`` (m/s).
        imu: Append the IMU's ``[ω, a_x, a_y]`` (gyro rad/s, period-averaged specific force m/s²).
        encoder_noise: Std (m/s, ≥ 0) of each encoder reading's white noise.
        gyro_noise: Std (rad/s, ≥ 0) of the gyro's white noise.
        accelerometer_noise: Std (m/s², ≥ 0) of each accelerometer axis's white noise.
        encoder_range: Largest |e_i| (m/s, > 0) an encoder reports (default 50 m/s: 200 rad/s on the paper's r).
        gyro_range: Largest |ω| (rad/s, > 0) the gyro reports (default 2000 °/s, a common MEMS range).
        accelerometer_range: Largest |a| per axis (m/s², > 0; default 16 g₀, a common MEMS range).

    Raises:
        ValueError: A numeric field out of its range, or no sensor at all (the message names ``Sensors.<field>``).
        TypeError: ``encoders``/``imu`` not a bool, or a numeric field that is not a real number.
    """

    encoders: bool = True
    imu: bool = True
    encoder_noise: float = 0.0
    gyro_noise: float = 0.0
    accelerometer_noise: float = 0.0
    encoder_range: float = 50.0
    gyro_range: float = math.radians(2000.0)
    accelerometer_range: float = 16.0 * STANDARD_GRAVITY

    def __post_init__(self) -> None:
        for name in ("encoders", "imu"):
            value = getattr(self, name)
            if not isinstance(value, (bool, np.bool_)):
                raise validation.ArgumentTypeError(
                    f"Sensors.{name} must be a bool, got {type(value).__name__} {value!r}"
                )
            object.__setattr__(self, name, bool(value))
        if not (self.encoders or self.imu):
            raise ValueError("Sensors.encoders and Sensors.imu are both False: at least one sensor is needed")
        for name, ((low, high), unit) in SENSOR_RANGES.items():
            value = validation.real_number(getattr(self, name), f"Sensors.{name}", unit)
            if not (math.isfinite(value) and low <= value <= high):
                raise ValueError(f"Sensors.{name} must lie in [{low:g}, {high:g}] ({unit}), got {value!r}")
            object.__setattr__(self, name, value)

    @property
    def dim(self) -> int:
        """Columns of a reading: 2 (encoders) + 3 (IMU)."""
        return 2 * self.encoders + 3 * self.imu

    def columns(self) -> tuple[str, ...]:
        """The names of a reading's columns, in order."""
        return ("e_L", "e_R") * self.encoders + ("ω_gyro", "a_x", "a_y") * self.imu

    def units(self) -> tuple[str, ...]:
        """Each column's unit."""
        return ("m/s", "m/s") * self.encoders + ("rad/s", "m/s²", "m/s²") * self.imu

    def limits(self) -> NDArray[np.float64]:
        """Each column's range (the reading saturates at ± this)."""
        encoders = [self.encoder_range] * 2 * self.encoders
        imu = [self.gyro_range, self.accelerometer_range, self.accelerometer_range] * self.imu
        return np.array(encoders + imu, dtype=np.float64)

    def noise_std(self) -> NDArray[np.float64]:
        """Each column's noise std (0: noise-free)."""
        encoders = [self.encoder_noise] * 2 * self.encoders
        imu = [self.gyro_noise, self.accelerometer_noise, self.accelerometer_noise] * self.imu
        return np.array(encoders + imu, dtype=np.float64)

    @property
    def noisy(self) -> bool:
        """Whether any column has noise."""
        return bool(np.any(self.noise_std() > 0.0))


def _states(state: ArrayLike, name: str = "state") -> NDArray[np.float64]:
    array = validation.real_array(state, name, "shape (..., n), n in {5, 7, 8, 10} (info['state'])")
    if array.ndim == 0 or array.shape[-1] not in _SLIP_WIDTHS + _NO_SLIP_WIDTHS:
        raise ValueError(
            f"{name} must be plant states of shape (..., n) with n in {{5, 7, 8, 10}} (info['state']), "
            f"got shape {array.shape}"
        )
    return array


def slip_components(state: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(s, σ_L, σ_R)`` (m/s) of plant states (..., n): columns 5–7 with traction (n = 8, 10), zeros without."""
    state = _states(state)
    if state.shape[-1] in _SLIP_WIDTHS:
        return state[..., 5], state[..., 6], state[..., 7]
    zeros = np.zeros(state.shape[:-1])
    return zeros, zeros, zeros


def mass_centre_velocity(state: ArrayLike, d: ArrayLike) -> NDArray[np.float64]:
    """ṗ = R(θ) (v, s + d ω) (..., 2) (m/s): the mass centre's world velocity (``d`` (m) broadcast per row)."""
    state = _states(state)
    s, _, _ = slip_components(state)
    theta, v, omega = state[..., 2], state[..., 3], state[..., 4]
    lateral = s + np.asarray(d, dtype=np.float64) * omega
    cos, sin = np.cos(theta), np.sin(theta)
    return np.stack([v * cos - lateral * sin, v * sin + lateral * cos], axis=-1)


def wheel_encoders(state: ArrayLike, track: ArrayLike) -> NDArray[np.float64]:
    """``[e_L, e_R]`` (..., 2) (m/s): the rim speeds w_i + σ_i (:func:`pbc_envs.traction.rim_speeds`; the track
    ``track`` = l (m))."""
    state = _states(state)
    _, sigma_left, sigma_right = slip_components(state)
    track = np.asarray(track, dtype=np.float64)
    return np.stack(np.broadcast_arrays(*rim_speeds(state[..., 3], state[..., 4], sigma_left, sigma_right, track)), -1)


def gyro(state: ArrayLike) -> NDArray[np.float64]:
    """ω (...,) (rad/s): the gyro's yaw rate."""
    return _states(state)[..., 4].copy()


def specific_force(previous: ArrayLike, state: ArrayLike, d: ArrayLike, dt: float) -> NDArray[np.float64]:
    """``[a_x, a_y]`` (..., 2) (m/s²): R(θ_k)ᵀ (ṗ_k − ṗ_{k−1}) / Δt, the accelerometer's planar specific force
    averaged over the period Δt = ``dt`` (s) from ``previous`` (the states one period earlier) to ``state``."""
    dt = validation.check_positive(dt, "dt", "s")
    previous, state = _states(previous, "previous"), _states(state)
    if previous.shape != state.shape:
        raise ValueError(f"previous and state must have one shape, got {previous.shape} and {state.shape}")
    change = (mass_centre_velocity(state, d) - mass_centre_velocity(previous, d)) / dt
    cos, sin = np.cos(state[..., 2]), np.sin(state[..., 2])
    return np.stack([cos * change[..., 0] + sin * change[..., 1], cos * change[..., 1] - sin * change[..., 0]], -1)


def readings(
    previous: ArrayLike,
    state: ArrayLike,
    d: ArrayLike,
    track: ArrayLike,
    dt: float,
    sensors: Sensors | None = None,
) -> NDArray[np.float64]:
    """The noise-free reading (..., ``sensors.dim``) of :class:`Sensors` (default: both blocks) at ``state``, one
    period ``dt`` after ``previous`` (equal to ``state`` right after a reset: zero specific force), saturated at
    the sensors' ranges. ``d`` (m): the mass centre's distance ahead of the axle; ``track`` = l (m)."""
    sensors = Sensors() if sensors is None else sensors
    if not isinstance(sensors, Sensors):
        raise validation.ArgumentTypeError(f"sensors must be a pbc_envs.Sensors, got {sensors!r}")
    state = _states(state)
    parts = []
    if sensors.encoders:
        parts.append(wheel_encoders(state, track))
    if sensors.imu:
        parts.append(gyro(state)[..., None])
        parts.append(specific_force(previous, state, d, dt))
    limits = sensors.limits()
    return np.clip(np.concatenate(parts, axis=-1), -limits, limits)
