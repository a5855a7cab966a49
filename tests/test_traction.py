"""Wheels that slip and motors that lag: the physics against references, its limits, and the env options."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.integrate import solve_ivp

import pbc_envs
from pbc_envs import Actuator, RobotParams, Traction, actuator, dynamics, traction
from pbc_envs.formation_v0 import parallel_env

PARAMS = RobotParams()
TASK_IDS = ("pbc_envs/DiffDriveStabilize-v2", "pbc_envs/DiffDriveTrack-v2")


def _inputs(t: float) -> np.ndarray:
    """A rich input signal (N, N·m), well beyond the grip of wet floors."""
    return np.array([30.0 * math.sin(1.3 * t) + 5.0, 20.0 * math.cos(0.7 * t) - 8.0 * math.sin(2.9 * t)])


def _slip_rhs(grip: Traction, damping=(2.0, 1.0)):
    return lambda t, z: traction.slip_vector_field(z, _inputs(t), PARAMS, grip, damping)


@pytest.mark.parametrize("grip", [Traction(mu=0.3, stiffness=50.0), Traction(mu=0.05, stiffness=400.0)])
def test_energy_balance_along_solve_ivp(grip):
    """dH/dt = yᵀτ − b_v v² − b_ω ω² + s F_s − Σ σ_i F_i ≤ yᵀτ pointwise (y the wheel speeds, τ the motor torques),
    and H(T) − H(0) ≤ ∫ yᵀτ dt."""
    damping = (2.0, 1.0)
    z0 = np.array([0.3, -0.2, 0.4, 0.5, -0.3, 0.05, 0.02, -0.04])
    solution = solve_ivp(
        _slip_rhs(grip, damping), (0.0, 8.0), z0, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True
    )
    times = np.linspace(0.0, 8.0, 2001)
    states = solution.sol(times).T
    inputs = np.stack([_inputs(t) for t in times])
    energy = traction.slip_hamiltonian(states, PARAMS)
    supply = traction.motor_power(states, inputs, PARAMS)
    # dH/dt by finite differences of H along the accurate solution, against the balance's right-hand side
    derivative = np.gradient(energy, times, edge_order=2)
    friction = states[:, 5] * traction.lateral_force(states, PARAMS, grip)
    spin = np.sum(states[:, 6:8] * traction.ground_forces(states, PARAMS, grip), axis=-1)
    balance = supply - damping[0] * states[:, 3] ** 2 - damping[1] * states[:, 4] ** 2 + friction - spin
    interior = slice(5, -5)
    scale = max(1.0, float(np.max(np.abs(supply))))
    assert np.max(np.abs(derivative - balance)[interior]) < 1e-3 * scale
    # pointwise with the exact vector field: the chain rule dH/dt = ∇H · f
    rhs = _slip_rhs(grip, damping)
    step = 1e-6
    for index in range(0, times.size, 97):
        z, f = states[index], rhs(times[index], states[index])
        exact = traction.slip_hamiltonian(z + step * f, PARAMS) - traction.slip_hamiltonian(z - step * f, PARAMS)
        assert exact / (2 * step) == pytest.approx(balance[index], rel=1e-6, abs=1e-6)
    assert np.all(friction <= 0.0) and np.all(spin >= 0.0)
    assert np.all(balance <= supply + 1e-12)
    supplied = np.concatenate([[0.0], np.cumsum(0.5 * (supply[1:] + supply[:-1]) * np.diff(times))])
    assert np.all(energy - energy[0] <= supplied + 1e-5)
    assert np.ptp(states[:, 5]) > 1e-3 and np.ptp(states[:, 6:8]) > 1e-2  # it does slip, both ways
    limit = grip.lateral_limit(PARAMS.m)
    assert np.all(np.abs(traction.ground_forces(states, PARAMS, grip)) <= 0.5 * limit)  # bounded by the grip


def test_zero_slip_rates_are_the_paper_plant():
    """At zero slip the pose and v rates are the paper's; with the constraint forces the model is eq. (24)."""
    grip = Traction(mu=1e6, stiffness=1.0)
    state = np.array([0.1, 0.2, 0.3, 0.7, -0.4])
    inputs = np.array([3.0, -1.5])
    slipping = traction.slip_vector_field(np.concatenate([state, np.zeros(3)]), inputs, PARAMS, grip)
    paper = dynamics.vector_field(state, inputs, PARAMS)
    np.testing.assert_allclose(slipping[:3], paper[:3], rtol=1e-12, atol=1e-12)
    # the no-slip energy is the paper's H
    padded = np.concatenate([state, np.zeros(3)])
    assert float(traction.slip_hamiltonian(padded, PARAMS)) == pytest.approx(float(dynamics.hamiltonian(state, PARAMS)))


def test_slip_converges_to_the_no_slip_plant_as_grip_grows():
    """Under the same held inputs, the slipping trajectory tends to the paper's as μ and c grow."""
    state0 = np.array([0.0, 0.0, 0.2, 0.3, 0.1])
    dt, steps = 0.05, 60
    inputs = np.stack([_inputs(k * dt) for k in range(steps)])
    reference = [state0]
    for u in inputs:
        reference.append(dynamics.rk4_step(reference[-1], u, PARAMS, dt, substeps=20))
    errors = []
    for mu, stiffness in ((0.5, 50.0), (5.0, 500.0), (50.0, 5000.0), (500.0, 50000.0)):
        grip = Traction(mu=mu, stiffness=stiffness)
        rate = traction.slip_rate(PARAMS, grip)
        substeps = max(20, math.ceil(dt * rate * 1.5))
        z = np.concatenate([state0, np.zeros(3)])
        worst = 0.0
        for k, u in enumerate(inputs):
            z = traction.slip_rk4_step(z, u, PARAMS, grip, dt, substeps=substeps)
            worst = max(worst, float(np.max(np.abs(z[:5] - reference[k + 1]))))
        errors.append(worst)
    assert all(later < earlier for earlier, later in zip(errors, errors[1:], strict=False)), errors
    assert errors[0] > 0.1 and errors[-1] < 2e-3, errors


def test_env_state_layout_and_default_unchanged():
    """``traction``/``actuator`` None is the paper's env bit for bit; with them the state grows by s and a."""
    for env_id in TASK_IDS:
        plain, explicit = gym.make(env_id), gym.make(env_id, traction=None, actuator=None)
        a, _ = plain.reset(seed=3)
        b, _ = explicit.reset(seed=3)
        rng = np.random.default_rng(0)
        for _ in range(50):
            action = rng.uniform(-1, 1, 2).astype(np.float32)
            a, ra, *_, ia = plain.step(action)
            b, rb, *_, ib = explicit.step(action)
        assert np.array_equal(a, b) and ra == rb and np.array_equal(ia["state"], ib["state"])
        assert ia["state"].shape == (5,)
        slipping = gym.make(env_id, traction=Traction(mu=0.4, stiffness=80.0))
        _, info = slipping.reset(seed=3)
        assert info["state"].shape == (8,) and not info["state"][5:].any()
        both = gym.make(env_id, traction=Traction(), actuator=Actuator(0.1, 4.0))
        _, info = both.reset(seed=3)
        assert info["state"].shape == (10,)


def test_instant_motors_are_no_motors_bit_for_bit():
    """Actuator(T = 0, ρ = ∞) applies the command itself: the trajectory equals the env without it."""
    plain = gym.make(TASK_IDS[1])
    instant = gym.make(TASK_IDS[1], actuator=Actuator(time_constant=0.0, rate_limit=math.inf))
    plain.reset(seed=1)
    instant.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(100):
        action = rng.uniform(-1.2, 1.2, 2).astype(np.float32)
        _, ra, *_, ia = plain.step(action)
        _, rb, *_, ib = instant.step(action)
        assert np.array_equal(ia["state"], ib["state"][:5]) and ra == rb
        np.testing.assert_array_equal(ib["state"][5:], np.clip(action, -1, 1).astype(np.float64))


def test_motor_lag_and_slew_rate():
    """The first-order lag reaches 1 − e^{−t/T} of a step; the slew rate caps every change at ρ dt."""
    dt, lag = 0.05, Actuator(time_constant=0.2)
    retention = lag.retention(dt)
    output = 0.0
    for _ in range(8):
        output = actuator.actuator_output(output, 1.0, retention, math.inf)
    assert output == pytest.approx(1.0 - math.exp(-8 * dt / 0.2), rel=1e-12)
    slew = Actuator(time_constant=0.0, rate_limit=4.0)
    outputs = [0.0]
    for command in (1.0, 1.0, 1.0, -1.0, -1.0):
        outputs.append(float(actuator.actuator_output(outputs[-1], command, 0.0, slew.rate_limit * dt)))
    np.testing.assert_allclose(outputs, [0.0, 0.2, 0.4, 0.6, 0.4, 0.2], atol=1e-12)
    env = gym.make(TASK_IDS[0], actuator=Actuator(time_constant=0.0, rate_limit=4.0))
    env.reset(seed=0)
    previous = np.zeros(2)
    for _ in range(10):
        *_, info = env.step(np.array([1.0, -1.0], dtype=np.float32))
        assert np.all(np.abs(info["state"][5:] - previous) <= 4.0 * 0.05 + 1e-12)
        previous = info["state"][5:]


def test_env_step_matches_the_reference_integrator():
    """The env's compiled slipping step equals :func:`pbc_envs.traction.slip_rk4_step` with the same substeps."""
    grip = Traction(mu=0.3, stiffness=100.0)
    env = gym.make(TASK_IDS[1], traction=grip).unwrapped
    env.reset(seed=2)
    state = env.state.copy()
    action = np.array([0.8, -0.6], dtype=np.float32)
    *_, info = env.step(action)
    limits = np.array(env.action_limits)
    expected = traction.slip_rk4_step(
        state, action.astype(np.float64) * limits, PARAMS, grip, env.config.dt, substeps=env.config.slip_substeps
    )
    assert np.any(expected[5:] != 0.0)
    np.testing.assert_allclose(info["state"], expected, rtol=1e-12, atol=1e-12)
    assert info["energy"] == pytest.approx(float(traction.slip_hamiltonian(expected, PARAMS)), rel=1e-12)


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_check_env_with_traction_and_motors(env_id):
    env = gym.make(env_id, traction=Traction(mu=0.2, stiffness=60.0), actuator=Actuator(0.1, 5.0)).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    assert [str(w.message) for w in caught] == []


def test_vector_env_rows_equal_single_envs():
    kwargs = {
        "traction": Traction(mu=0.3, stiffness=80.0),
        "actuator": Actuator(0.05, 6.0),
        "randomization": {"m": (0.8, 1.2), "mu": (0.5, 2.0), "time_constant": (0.5, 2.0)},
    }
    vector = gym.make_vec(TASK_IDS[1], num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    singles = [gym.make(TASK_IDS[1], **kwargs) for _ in range(3)]
    vector.reset(seed=[10, 11, 12])
    for index, env in enumerate(singles):
        env.reset(seed=10 + index)
    rng = np.random.default_rng(5)
    for _ in range(40):
        actions = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        _, rewards, _, _, info = vector.step(actions)
        for index, env in enumerate(singles):
            _, reward, *_, single_info = env.step(actions[index])
            np.testing.assert_allclose(info["state"][index], single_info["state"], rtol=1e-12, atol=1e-13)
            assert rewards[index] == pytest.approx(reward, rel=1e-12)


def test_randomized_traction_draws_per_episode_and_keeps_the_plant_draws():
    """The drivetrain's factors are drawn after the plant's: a seed's start and plant are those without them."""
    ranges = {"m": (0.7, 1.5), "damping": (0.5, 1.0)}
    plain = gym.make(TASK_IDS[0], damping=(1.0, 1.0), randomization=ranges).unwrapped
    wet = gym.make(
        TASK_IDS[0],
        damping=(1.0, 1.0),
        traction=Traction(),
        randomization={**ranges, "mu": (0.1, 1.0), "stiffness": (0.5, 1.0)},
    ).unwrapped
    grips = set()
    for seed in range(4):
        _, a = plain.reset(seed=seed)
        _, b = wet.reset(seed=seed)
        np.testing.assert_array_equal(a["state"], b["state"][:5])
        assert plain.plant_params == wet.plant_params
        grips.add(float(wet._coefficients[15]))  # the lateral limit column
    assert len(grips) == 4


def test_formation_env_with_traction():
    from pettingzoo.test import parallel_api_test

    env = parallel_env(mode="track", traction=Traction(mu=0.3, stiffness=80.0), actuator=Actuator(0.1))
    parallel_api_test(env, num_cycles=30)
    env.reset(seed=0)
    assert env.state().shape == (3 * 10,)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"traction": "wet"}, TypeError, "traction must be None or a pbc_envs.Traction"),
        ({"actuator": 0.1}, TypeError, "actuator must be None or a pbc_envs.Actuator"),
        ({"tracton": Traction()}, TypeError, "tracton"),
        ({"randomization": {"mu": (0.5, 1.0)}}, ValueError, "needs traction="),
        ({"randomization": {"rate_limit": (0.5, 1.0)}}, ValueError, "needs actuator="),
        ({"traction": Traction(stiffness=1e9)}, ValueError, "Traction.stiffness"),
    ],
)
def test_env_refuses_bad_drivetrain_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make(TASK_IDS[1], **kwargs)


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: Traction(mu=-0.5), r"Traction\.mu must lie in"),
        (lambda: Traction(mu=math.nan), r"Traction\.mu must lie in"),
        (lambda: Traction(stiffness=0.0), r"Traction\.stiffness must lie in"),
        (lambda: Traction(axle_load=1.5), r"Traction\.axle_load must lie in"),
        (lambda: Actuator(time_constant=-0.1), r"Actuator\.time_constant must lie in"),
        (lambda: Actuator(time_constant=math.inf), r"Actuator\.time_constant must lie in"),
        (lambda: Actuator(rate_limit=0.0), r"Actuator\.rate_limit must lie in"),
    ],
)
def test_parameters_refuse_impossible_values(build, match):
    with pytest.raises(ValueError, match=match):
        build()
    with pytest.raises(TypeError, match="Traction.mu"):
        Traction(mu="wet")  # type: ignore[arg-type]


def test_exports():
    assert pbc_envs.Traction is Traction and pbc_envs.Actuator is Actuator


@pytest.mark.long
def test_calibration_rows_reproduce():
    """The picked floors' rows of the shipped calibration table come back from its command's functions."""
    import json
    from pathlib import Path

    from pbc_envs.scenarios import ICE_MU, WET_MU, traction_for
    from pbc_eval.harness import evaluate_batch, scenario_set

    shipped = json.loads((Path(__file__).resolve().parents[1] / "docs/results/traction_calibration.json").read_text())
    for task, entry in shipped.items():
        seeds = [
            s.seed for s in scenario_set(task, entry["starts"], seed=entry["calibration_seed"], include_paper=False)
        ]
        base = float(np.mean(evaluate_batch("pbc-tuned", task, seeds)["rmse_position"]))
        assert base == pytest.approx(entry["no_slip_rmse"], rel=1e-9)
        for mu in (WET_MU[task], ICE_MU[task]):
            rmse = float(
                np.mean(evaluate_batch("pbc-tuned", task, seeds, {"traction": traction_for(mu)})["rmse_position"])
            )
            assert rmse == pytest.approx(entry["grid"][f"{mu:g}"]["rmse"], rel=1e-9)


def test_traction_world_scenarios_lie_where_they_say():
    """wet and ice inside the training grips of randomized-traction; the OOD rows outside its ranges."""
    from pbc_envs.scenarios import (
        BLACK_ICE_MU,
        ICE_MU,
        TRACTION_TRAINING_DELAY,
        TRAINING_ACTUATOR,
        TRAINING_DRIVETRAIN,
        TRAINING_TRACTION_MU,
        WET_MU,
        WORN_MOTORS,
        scenario_kwargs,
    )

    low, high = (TRAINING_TRACTION_MU * factor for factor in TRAINING_DRIVETRAIN["mu"])
    for task in ("track", "stabilize"):
        assert low <= ICE_MU[task] < WET_MU[task] <= high
        kwargs = scenario_kwargs(task, "randomized-traction")
        assert kwargs["randomization"]["mu"] == TRAINING_DRIVETRAIN["mu"]
        assert kwargs["control_delay"] == TRACTION_TRAINING_DELAY == (0, 4)
    assert BLACK_ICE_MU < low
    t_high = TRAINING_ACTUATOR.time_constant * TRAINING_DRIVETRAIN["time_constant"][1]
    rate_low = TRAINING_ACTUATOR.rate_limit * TRAINING_DRIVETRAIN["rate_limit"][0]
    assert WORN_MOTORS.time_constant > t_high and WORN_MOTORS.rate_limit < rate_low
    env = gym.make(TASK_IDS[1], **scenario_kwargs("track", "randomized-traction")).unwrapped
    grips = set()
    for seed in range(6):
        env.reset(seed=seed)
        terms = env.config.plant_terms(env.plant_coefficients)
        grips.add(round(terms["lateral_limit"] / (0.5 * 9.81 * terms["m"]), 6))
    assert len(grips) == 6 and all(low - 1e-9 <= mu <= high + 1e-9 for mu in grips)


@pytest.mark.long
def test_the_traction_figures_learners_are_its_json():
    """``experiments/traction_figure.py``'s shipped numbers come from its learners: the slip-gated residual (a
    sensed agent, read through pbc_envs.sensors) and a saved last model, each rolled out on the figure's start."""
    pytest.importorskip("stable_baselines3")
    import json

    from experiments import traction_figure as script

    shipped = json.loads(Path("docs/results/traction-figure/traction_figure.json").read_text())
    args = script.Args()
    agents = ["residual-sac-guarded-gated-traction", "models/track/residual-sac-guarded-traction/s0/final.zip"]
    for agent in agents:
        label, policy = script.learner(agent, args)
        run = script.rollout(policy, args.task, args.scenario, args.start_seed)
        rmse = float(np.sqrt(np.mean(run["errors"] ** 2)))
        assert rmse == pytest.approx(shipped[label]["rmse_position"], rel=1e-9), label
        assert np.max(np.abs(run["states"][:, 5])) == pytest.approx(shipped[label]["peak_lateral_slip"], rel=1e-9)
