"""Named mismatch scenarios: env kwargs that make the plant differ from what the controllers assume.

Every scenario is a dict of env keyword arguments (:mod:`pbc_envs.perturbations` explains each one); the
controllers are built with ``for_env`` and so always use the paper's parameters and no damping.

| Name | Plant vs. the controllers' model |
|---|---|
| ``nominal`` | identical (the paper's parameters, no damping, no noise) |
| ``heavy`` | m, I, J all +50 % (the plant is heavier and more inert than the model) |
| ``damped`` | unmodelled viscous damping R₂₂ = diag(10 N·s/m, 5 N·m·s/rad) |
| ``noisy`` | sensor noise: 2 cm on x, y; 0.02 on cos θ, sin θ; 0.05 m/s, rad/s on v, ω |
| ``delayed`` | one-step (50 ms) control delay |
| ``combined`` | ``heavy`` + ``damped`` + ``noisy`` + ``delayed`` + per-episode ±10 % m, I, J and ±20 % damping |
| ``randomized`` | the training distribution of the shipped agents: per episode m, I, J × U(0.7, 1.8), damping |
|                | R₂₂ = diag(10, 5) × U(0.01, 1.5), delay k ∈ {0, 1, 2}, clean sensors: it covers the nominal |
|                | plant and every plant mismatch above (and more), so agents are trained for robustness; the |
|                | ``noisy`` test scenario then measures what sensor noise costs them |
| ``ood-light`` | out of the training distribution: m, I, J × 0.5 (below ``randomized``'s 0.7) and the mass |
|                | centre closer to the axle, d × 0.7 (never randomized); no damping, no delay |
| ``ood-sluggish`` | out of the training distribution: m, I, J × 2.2 (above 1.8), damping R₂₂ = diag(10, 5) × 2.5 |
|                | (above 1.5) and a 3-step (150 ms) control delay (above 2) |

The two ``ood-*`` scenarios (:data:`OUT_OF_DISTRIBUTION`) lie outside every range of ``randomized`` and are never
used for training, selection or tuning: they test what an agent does on plants it has not met.

**A world that needs learning** (wheels that slip, :class:`pbc_envs.Traction`; motors that lag,
:class:`pbc_envs.Actuator`):

| Name | Plant vs. the controllers' model |
|---|---|
| ``wet`` | a slippery floor: grip μ = :data:`WET_MU` (per task), slip stiffness c = μ N / s* (s* = 0.15 m/s) |
| ``ice`` | a floor where the tuned PBC spins its wheels: μ = :data:`ICE_MU` (per task) |
| ``lagging-motors`` | motors with a 150 ms torque lag and a 3 /s slew-rate limit (no slip) |
| ``randomized-traction`` | the training distribution of this world: ``randomized``'s plants, delay k ∈ {0…4}, per |
|                | episode μ = 8 × U(0.4, 2) (3.2–16: from icier than ``ice`` to grip the tuned PBC never |
|                | exceeds), c × U(0.4, 2), T = 0.15 s × U(0.05, 1.5), ρ = 3 /s × U(0.7, 10) |
| ``ood-black-ice`` | out of that distribution: μ = 2.5 (below 3.2), no motor lag |
| ``ood-worn-motors`` | out of that distribution: T = 0.35 s (above 0.225) and ρ = 1.5 /s (below 2.1), on ``wet`` |

The grips are *effective* values for the paper's robot (a 1 kg body whose wheels have 32 kg-equivalent spin
inertia, driven by up to 100 N): at rubber's μ ≈ 1 its tuned PBC spins the wheels and fails. ``wet`` and ``ice`` are
calibrated by ``experiments/calibrate_traction.py`` on 24 calibration starts (seed 2026, disjoint from every test
and selection set): ``wet`` is the grid μ whose RMSE ratio to the no-slip tuned PBC is closest to 1.4 within
[1.2, 1.6], ``ice`` the largest grid μ with a ratio ≥ 3. :data:`TRACTION_OUT_OF_DISTRIBUTION` are the two OOD
rows of this world.

Example:
    >>> from pbc_envs.scenarios import make_env, scenario_kwargs
    >>> env = make_env("track", "combined")
    >>> sorted(scenario_kwargs("track", "heavy"))
    ['nominal_params', 'params']
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from pbc_envs.actuator import Actuator
from pbc_envs.dynamics import RobotParams
from pbc_envs.perturbations import robot_sensor_noise
from pbc_envs.tasks import STABILIZE_OBS_DIM, TRACK_OBS_DIM
from pbc_envs.traction import Traction

__all__ = [
    "TASK_IDS",
    "SCENARIOS",
    "OUT_OF_DISTRIBUTION",
    "TRACTION_SCENARIOS",
    "TRACTION_OUT_OF_DISTRIBUTION",
    "TRACTION_TEST_SCENARIOS",
    "scenario_names",
    "scenario_kwargs",
    "make_env",
    "traction_for",
]

#: Gymnasium ids of the single-robot tasks.
TASK_IDS = {"stabilize": "pbc_envs/DiffDriveStabilize-v2", "track": "pbc_envs/DiffDriveTrack-v2"}
_OBS_DIM = {"stabilize": STABILIZE_OBS_DIM, "track": TRACK_OBS_DIM}

PAPER_PARAMS = RobotParams()
HEAVY_PARAMS = PAPER_PARAMS.scaled(m=1.5, I=1.5, J=1.5)
DAMPING = (10.0, 5.0)
SENSOR_NOISE = {"position": 0.02, "heading": 0.02, "velocity": 0.05}
RANDOMIZATION = {"m": (0.9, 1.1), "I": (0.9, 1.1), "J": (0.9, 1.1), "damping": (0.8, 1.2)}
#: The ``randomized`` scenario's ranges (factors of the paper's parameters and of :data:`DAMPING`).
TRAINING_RANDOMIZATION = {"m": (0.7, 1.8), "I": (0.7, 1.8), "J": (0.7, 1.8), "damping": (0.01, 1.5)}
TRAINING_DELAY = (0, 2)
LIGHT_PARAMS = PAPER_PARAMS.scaled(m=0.5, I=0.5, J=0.5, d=0.7)
SLUGGISH_PARAMS = PAPER_PARAMS.scaled(m=2.2, I=2.2, J=2.2)
SLUGGISH_DAMPING_FACTOR = 2.5
SLUGGISH_DELAY = 3
#: Test scenarios outside the training distribution (``randomized``'s ranges).
OUT_OF_DISTRIBUTION = ("ood-light", "ood-sluggish")

#: Saturation slip velocity s* (m/s) of the scenarios' tyres: c = μ N / s* (peak grip near 15 % slip at 1 m/s).
SATURATION_SLIP = 0.15
#: Grip μ of ``wet`` and ``ice`` per task (``experiments/calibrate_traction.py``; see the module docstring).
WET_MU = {"track": 6.0, "stabilize": 8.0}
ICE_MU = {"track": 5.5, "stabilize": 4.0}
LAGGING_MOTORS = Actuator(time_constant=0.15, rate_limit=3.0)
#: ``randomized-traction``: the base traction and motors and their factor ranges.
TRAINING_TRACTION_MU = 8.0
#: ``randomized-traction``'s control delay (steps of 50 ms): wider than ``randomized``'s 0–2, because a residual guarded
#: on the observation's wheel speeds while its input acts k steps later broke at k = 4 when trained on 0–2 (one tracking
#: seed +43.5 %, ``docs/results/stress-plants``); 6 stays outside it, the test of what the agents do beyond training.
TRACTION_TRAINING_DELAY = (0, 4)
TRAINING_ACTUATOR = Actuator(time_constant=0.15, rate_limit=3.0)
TRAINING_DRIVETRAIN = {
    "mu": (0.4, 2.0),
    "stiffness": (0.4, 2.0),
    "time_constant": (0.05, 1.5),
    "rate_limit": (0.7, 10.0),
}
BLACK_ICE_MU = 2.5
WORN_MOTORS = Actuator(time_constant=0.35, rate_limit=1.5)
#: The named scenarios of the traction world and its two OOD rows.
TRACTION_SCENARIOS = ("wet", "ice", "lagging-motors")
TRACTION_OUT_OF_DISTRIBUTION = ("ood-black-ice", "ood-worn-motors")
#: The traction world's test rows: the no-slip world's nominal and ``combined``, its floors and motors, its OOD rows.
TRACTION_TEST_SCENARIOS = ("nominal", "combined", *TRACTION_SCENARIOS, *TRACTION_OUT_OF_DISTRIBUTION)


def traction_for(mu: float) -> Traction:
    """The scenarios' tyres at grip ``mu``: stiffness c = μ N / s* for the paper's robot (N = m g / 2)."""
    grip = Traction(mu=mu)
    return Traction(mu=mu, stiffness=grip.lateral_limit(PAPER_PARAMS.m) / SATURATION_SLIP)


def _heavy(task: str) -> dict[str, Any]:
    return {"params": HEAVY_PARAMS, "nominal_params": PAPER_PARAMS}


def _damped(task: str) -> dict[str, Any]:
    return {"damping": DAMPING}


def _noisy(task: str) -> dict[str, Any]:
    return {"observation_noise": robot_sensor_noise(_OBS_DIM[task], **SENSOR_NOISE)}


def _delayed(task: str) -> dict[str, Any]:
    return {"control_delay": 1}


def _combined(task: str) -> dict[str, Any]:
    return {**_heavy(task), **_damped(task), **_noisy(task), **_delayed(task), "randomization": dict(RANDOMIZATION)}


def _randomized(task: str) -> dict[str, Any]:
    return {**_damped(task), "control_delay": TRAINING_DELAY, "randomization": dict(TRAINING_RANDOMIZATION)}


def _ood_light(task: str) -> dict[str, Any]:
    return {"params": LIGHT_PARAMS, "nominal_params": PAPER_PARAMS}


def _ood_sluggish(task: str) -> dict[str, Any]:
    damping = tuple(SLUGGISH_DAMPING_FACTOR * value for value in DAMPING)
    return {
        "params": SLUGGISH_PARAMS,
        "nominal_params": PAPER_PARAMS,
        "damping": damping,
        "control_delay": SLUGGISH_DELAY,
    }


def _wet(task: str) -> dict[str, Any]:
    return {"traction": traction_for(WET_MU[task])}


def _ice(task: str) -> dict[str, Any]:
    return {"traction": traction_for(ICE_MU[task])}


def _lagging_motors(task: str) -> dict[str, Any]:
    return {"actuator": LAGGING_MOTORS}


def _randomized_traction(task: str) -> dict[str, Any]:
    randomization = {**TRAINING_RANDOMIZATION, **TRAINING_DRIVETRAIN}
    return {
        **_randomized(task),
        "control_delay": TRACTION_TRAINING_DELAY,
        "randomization": randomization,
        "traction": traction_for(TRAINING_TRACTION_MU),
        "actuator": TRAINING_ACTUATOR,
    }


def _ood_black_ice(task: str) -> dict[str, Any]:
    return {"traction": traction_for(BLACK_ICE_MU)}


def _ood_worn_motors(task: str) -> dict[str, Any]:
    return {**_wet(task), "actuator": WORN_MOTORS}


SCENARIOS = {
    "nominal": lambda task: {},
    "heavy": _heavy,
    "damped": _damped,
    "noisy": _noisy,
    "delayed": _delayed,
    "combined": _combined,
    "randomized": _randomized,
    "ood-light": _ood_light,
    "ood-sluggish": _ood_sluggish,
    "wet": _wet,
    "ice": _ice,
    "lagging-motors": _lagging_motors,
    "randomized-traction": _randomized_traction,
    "ood-black-ice": _ood_black_ice,
    "ood-worn-motors": _ood_worn_motors,
}


def scenario_names() -> list[str]:
    """Names accepted by :func:`scenario_kwargs` and :func:`make_env`."""
    return list(SCENARIOS)


def scenario_kwargs(task: str, scenario: str | dict[str, Any] = "nominal") -> dict[str, Any]:
    """Env kwargs of a named scenario for ``task`` (``"stabilize"`` or ``"track"``); a dict is returned as a copy."""
    if task not in TASK_IDS:
        raise ValueError(f"task must be one of {list(TASK_IDS)}, got {task!r}")
    if isinstance(scenario, dict):
        return dict(scenario)
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {scenario_names()} or a dict of env kwargs, got {scenario!r}")
    return SCENARIOS[scenario](task)


def make_env(task: str, scenario: str | dict[str, Any] = "nominal", **overrides: Any) -> gym.Env:
    """``gym.make`` the task's env with the scenario's kwargs, updated by ``overrides`` (e.g. ``render_mode``)."""
    import pbc_envs  # noqa: F401 - registers the env ids

    return gym.make(TASK_IDS[task], **{**scenario_kwargs(task, scenario), **overrides})
