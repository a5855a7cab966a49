"""The opt-in sensors (pbc_envs.sensors, pbc_envs.wrappers) and the learners' ``features="sensors"``."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.integrate import solve_ivp

import pbc_envs
from agents.residual.agent import ResidualAgent
from agents.residual.envs import ResidualWrapper, ZeroPolicy
from baselines import PBCTracker
from pbc_envs import sensors
from pbc_envs.dynamics import RobotParams
from pbc_envs.scenarios import TASK_IDS, make_env, scenario_kwargs
from pbc_envs.sensors import Sensors
from pbc_envs.traction import Traction, slip_vector_field
from pbc_envs.wrappers import SensedObservation, SensedVectorObservation

PARAMS = RobotParams()
HALF = 0.5 * PARAMS.l


def _rollout(env, actions, seed=0):
    observation, info = env.reset(seed=seed)
    observations, states = [observation], [info["state"]]
    for action in actions:
        observation, _, terminated, truncated, info = env.step(action)
        observations.append(observation)
        states.append(info["state"])
        if terminated or truncated:
            break
    return np.array(observations), np.array(states)


def _actions(n, seed=1):
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (n, 2)).astype(np.float32)


def test_no_slip_encoders_are_the_ground_speeds():
    env = SensedObservation(gym.make(TASK_IDS["track"]))
    observations, states = _rollout(env, _actions(40))
    v, omega = states[:, 3], states[:, 4]
    expected = np.stack([v - HALF * omega, v + HALF * omega], axis=1).astype(np.float32)
    np.testing.assert_array_equal(observations[:, 20:22], expected)
    np.testing.assert_array_equal(observations[:, 22], omega.astype(np.float32))
    # a slipping state with zero slip reads what the paper's state reads
    padded = np.concatenate([states, np.zeros((len(states), 3))], axis=1)
    np.testing.assert_array_equal(sensors.wheel_encoders(padded, PARAMS.l), sensors.wheel_encoders(states, PARAMS.l))


def test_large_grip_tends_to_no_slip():
    kwargs = {"dt": 0.01}
    actions = _actions(100, seed=3) * 0.3
    _, plain = _rollout(SensedObservation(gym.make(TASK_IDS["track"], **kwargs)), actions)
    grippy = SensedObservation(gym.make(TASK_IDS["track"], traction=Traction(mu=1e3, stiffness=1e4), **kwargs))
    observations, states = _rollout(grippy, actions)
    ground = np.stack([states[:, 3] - HALF * states[:, 4], states[:, 3] + HALF * states[:, 4]], axis=1)
    assert np.max(np.abs(observations[:, 20:22] - ground)) < 2e-3  # σ = O(force / c) ≈ 0
    np.testing.assert_allclose(states[:, :5], plain, atol=2e-2)


def test_steady_circle_period_average_is_exact_and_tends_to_centripetal():
    v, omega, s, d, dt = 0.8, 1.5, 0.05, PARAMS.d, 0.05
    lateral = s + d * omega
    theta = np.array([0.3, 0.3 + omega * dt])
    states = np.array([[0.0, 0.0, th, v, omega, s, 0.0, 0.0] for th in theta])
    force = sensors.specific_force(states[0], states[1], d, dt)
    phi = omega * dt
    exact = [(v * (1 - np.cos(phi)) - lateral * np.sin(phi)) / dt, (v * np.sin(phi) + lateral * (1 - np.cos(phi))) / dt]
    np.testing.assert_allclose(force, exact, rtol=1e-12, atol=1e-12)
    # the instantaneous specific force of the steady circle is (−ω L, v ω): the period average is within O(ω Δt)
    error = np.abs(force - [-omega * lateral, v * omega])
    assert np.all(error <= np.hypot(v, lateral) * omega * phi)
    small = 1e-4
    states[1, 2] = 0.3 + omega * small
    np.testing.assert_allclose(
        sensors.specific_force(states[0], states[1], d, small), [-omega * lateral, v * omega], rtol=1e-3
    )


def test_period_average_tends_to_the_true_acceleration_along_solve_ivp():
    traction, inputs = Traction(mu=6.0, stiffness=200.0), np.array([30.0, 8.0])
    start = np.array([0.0, 0.0, 0.2, 0.5, 0.4, 0.02, 0.1, -0.05])

    def field(_, x):
        return slip_vector_field(x, inputs, PARAMS, traction)

    t_end, dt = 0.5, 1e-4
    solution = solve_ivp(field, (0.0, t_end), start, method="DOP853", rtol=1e-11, atol=1e-12, dense_output=True)
    previous, state = solution.sol(t_end - dt), solution.sol(t_end)
    average = sensors.specific_force(previous, state, PARAMS.d, dt)
    derivative = field(t_end, state)
    lateral = state[5] + PARAMS.d * state[4]
    true = [derivative[3] - state[4] * lateral, derivative[5] + PARAMS.d * derivative[4] + state[4] * state[3]]
    np.testing.assert_allclose(average, true, rtol=1e-3, atol=1e-3)


def test_ice_fast_turn_encoders_read_the_wheel_slip():
    env = SensedObservation(make_env("track", "ice"))
    turn = np.tile(np.array([[0.2, 1.0]], np.float32), (60, 1))
    observations, states = _rollout(env, turn)
    ground = np.stack([states[:, 3] - HALF * states[:, 4], states[:, 3] + HALF * states[:, 4]], axis=1)
    np.testing.assert_allclose(observations[:, 20:22], ground + states[:, 6:8], rtol=1e-6, atol=1e-6)
    assert np.max(np.abs(states[:, 6:8])) > 0.5  # the wheels spin: encoders and ground speeds differ by σ


def test_batch_equals_rows():
    rng = np.random.default_rng(4)
    previous, state = rng.normal(size=(6, 8)), rng.normal(size=(6, 8))
    d = rng.uniform(0.5, 1.5, 6)
    batch = sensors.readings(previous, state, d, PARAMS.l, 0.05)
    rows = np.array([sensors.readings(previous[i], state[i], d[i], PARAMS.l, 0.05) for i in range(6)])
    np.testing.assert_array_equal(batch, rows)
    assert batch.shape == (6, 5)
    only_imu = sensors.readings(previous, state, d, PARAMS.l, 0.05, Sensors(encoders=False))
    np.testing.assert_array_equal(only_imu, batch[:, 2:])


@pytest.mark.parametrize("scenario", ["ice", "randomized-traction"])
def test_vector_wrapper_equals_single_wrappers(scenario):
    chosen = Sensors(encoder_noise=0.01, gyro_noise=0.002, accelerometer_noise=0.05)
    kwargs = {**scenario_kwargs("track", scenario), "episode_seconds": 1.0}  # autoresets inside the run
    n, steps, seed = 3, 45, 7
    vector = SensedVectorObservation(
        gym.make_vec(TASK_IDS["track"], num_envs=n, vectorization_mode="vector_entry_point", **kwargs), chosen
    )
    actions = _actions(steps * n, seed=5).reshape(steps, n, 2)
    observations = [vector.reset(seed=seed)[0]]
    for action in actions:
        observations.append(vector.step(action)[0])
    observations = np.array(observations)
    for row in range(n):
        single = SensedObservation(gym.make(TASK_IDS["track"], **kwargs), chosen)
        expected, ended = [single.reset(seed=seed + row)[0]], False
        for action in actions[:, row]:
            if ended:  # the vector env's next-step autoreset
                expected.append(single.reset()[0])
                ended = False
                continue
            observation, _, terminated, truncated, _ = single.step(action)
            expected.append(observation)
            ended = terminated or truncated
        np.testing.assert_array_equal(observations[:, row], np.array(expected))


def test_deterministic_and_env_untouched():
    chosen = Sensors(encoder_noise=0.02, accelerometer_noise=0.1)
    first = _rollout(SensedObservation(make_env("track", "noisy"), chosen), _actions(30))[0]
    second = _rollout(SensedObservation(make_env("track", "noisy"), chosen), _actions(30))[0]
    np.testing.assert_array_equal(first, second)
    plain = _rollout(make_env("track", "noisy"), _actions(30))[0]
    np.testing.assert_array_equal(first[:, :20], plain)  # the env's own columns (and noise) bit for bit
    assert not np.array_equal(
        first[:, 20:22], _rollout(SensedObservation(make_env("track", "noisy")), _actions(30))[0][:, 20:22]
    )


@pytest.mark.parametrize(
    ("kwargs", "error", "name"),
    [
        ({"encoder_noise": -0.1}, ValueError, "Sensors.encoder_noise"),
        ({"accelerometer_range": 0.0}, ValueError, "Sensors.accelerometer_range"),
        ({"gyro_noise": float("nan")}, ValueError, "Sensors.gyro_noise"),
        ({"gyro_range": "fast"}, TypeError, "Sensors.gyro_range"),
        ({"imu": "yes"}, TypeError, "Sensors.imu"),
        ({"encoders": False, "imu": False}, ValueError, "Sensors.encoders"),
        ({"encoder_nosie": 0.1}, TypeError, "encoder_nosie"),
    ],
)
def test_bad_sensors_are_refused_by_name(kwargs, error, name):
    with pytest.raises(error, match=name):
        Sensors(**kwargs)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="n in"):
        sensors.readings(np.zeros((2, 6)), np.zeros((2, 6)), 1.0, 1.2, 0.05)
    with pytest.raises(ValueError, match="one shape"):
        sensors.specific_force(np.zeros((2, 5)), np.zeros((3, 5)), 1.0, 0.05)
    with pytest.raises(ValueError, match="dt"):
        sensors.specific_force(np.zeros(5), np.zeros(5), 1.0, 0.0)
    with pytest.raises(TypeError, match="sensors"):
        SensedObservation(gym.make(TASK_IDS["track"]), sensors="imu")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="single-robot"):
        SensedObservation(gym.make("Pendulum-v1"))


@pytest.mark.parametrize("task", ["track", "stabilize"])
def test_check_env_without_warnings(task):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = SensedObservation(make_env(task, "wet").unwrapped, Sensors(gyro_noise=0.01))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
        sb3_check_env(SensedObservation(make_env(task, "wet"), Sensors(gyro_noise=0.01)), warn=True)
    # Gymnasium's checker says of every wrapper that it is one ("... has a wrapper applied to it ..."); nothing else
    messages = [str(warning.message) for warning in caught]
    assert [message for message in messages if "has a wrapper applied to it" not in message] == []


def test_residual_sensors_feature_base_reads_the_paper_observation():
    plain = make_env("track", "wet")
    with pytest.raises(ValueError, match="SensedObservation"):
        ResidualWrapper(plain, ZeroPolicy(), features="sensors")
    env = SensedObservation(make_env("track", "wet"))
    base = PBCTracker.for_env(env, "tuned")
    wrapper = ResidualWrapper(env, base, features="sensors")
    observation, _ = wrapper.reset(seed=0)
    assert observation.shape == (20 + 5 + 2,) == wrapper.observation_space.shape
    np.testing.assert_array_equal(observation[25:], base.predict(observation[:20])[0])
    observation, *_ = wrapper.step(np.zeros(2, np.float32))
    np.testing.assert_array_equal(observation[25:], base.predict(observation[:20])[0])


class _Zero:
    def predict(self, observation, deterministic=True):
        observation = np.asarray(observation)
        return np.zeros(observation.shape[:-1] + (2,), np.float32), None


def test_zero_residual_with_sensors_is_the_pbc_in_the_harness():
    from pbc_eval.harness import evaluate_batch

    kwargs = scenario_kwargs("track", "ice")
    pbc = PBCTracker.for_env(make_env("track", "ice"), "tuned")
    agent = ResidualAgent(_Zero(), pbc, features="sensors")
    assert agent.sensors == Sensors()
    seeds = [0, 1]
    ours, theirs = evaluate_batch(agent, "track", seeds, kwargs), evaluate_batch(pbc, "track", seeds, kwargs)
    for key in ("rmse_position", "episode_return"):
        np.testing.assert_array_equal(ours[key], theirs[key])


def test_sensors_exported():
    assert pbc_envs.Sensors is Sensors
