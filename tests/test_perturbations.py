"""Mismatch, noise, delay and domain randomization of the single-robot envs; the scenario registry."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import pbc_envs  # noqa: F401 - registers the envs
from pbc_envs import perturbations
from pbc_envs.dynamics import RobotParams
from pbc_envs.scenarios import make_env, scenario_kwargs, scenario_names

TRACK = "pbc_envs/DiffDriveTrack-v2"


def rollout(env, actions, seed=0):
    obs, info = env.reset(seed=seed)
    observations, states = [obs], [info["state"]]
    for action in actions:
        obs, _, _, _, info = env.step(action)
        observations.append(obs)
        states.append(info["state"])
    return np.array(observations), np.array(states)


ACTIONS = np.random.default_rng(1).uniform(-0.3, 0.3, size=(40, 2))


def test_defaults_draw_nothing_and_match_explicit_zeros():
    plain = rollout(gym.make(TRACK), ACTIONS)
    explicit = rollout(gym.make(TRACK, observation_noise=0.0, control_delay=0, randomization={}), ACTIONS)
    np.testing.assert_array_equal(plain[0], explicit[0])
    np.testing.assert_array_equal(plain[1], explicit[1])


def test_observation_noise_perturbs_only_the_observation():
    std = perturbations.robot_sensor_noise(20, position=0.1, heading=0.05, velocity=0.1)
    clean_obs, clean_states = rollout(gym.make(TRACK), ACTIONS)
    noisy_obs, noisy_states = rollout(gym.make(TRACK, observation_noise=std), ACTIONS)
    np.testing.assert_array_equal(clean_states, noisy_states)  # open loop: the plant does not see the noise
    difference = noisy_obs - clean_obs
    assert np.all(difference[:, 6:14] == 0.0)  # the reference is exact
    assert np.all(difference[:, 14:] != 0.0)  # the errors are measured with the robot's sensors
    assert 0.05 < np.std(difference[:, 0]) < 0.2
    # reproducible from the seed
    np.testing.assert_array_equal(noisy_obs, rollout(gym.make(TRACK, observation_noise=std), ACTIONS)[0])


def test_control_delay_applies_the_previous_action():
    _, delayed = rollout(gym.make(TRACK, control_delay=1), ACTIONS)
    _, shifted = rollout(gym.make(TRACK), np.vstack([np.zeros((1, 2)), ACTIONS[:-1]]))
    np.testing.assert_array_equal(delayed, shifted)


def test_randomization_changes_the_plant_per_episode_not_the_start():
    ranges = {"m": (0.5, 1.5), "I": (0.5, 1.5), "J": (0.8, 1.2), "d": (0.9, 1.1), "damping": (0.5, 1.5)}
    env = gym.make(TRACK, damping=(2.0, 1.0), randomization=ranges)
    plain = gym.make(TRACK)
    masses = []
    for seed in range(5):
        _, info = env.reset(seed=seed)
        _, plain_info = plain.reset(seed=seed)
        np.testing.assert_array_equal(info["state"], plain_info["state"])
        base = env.unwrapped
        masses.append(base.plant_params.m)
        assert 0.5 <= base.plant_params.m <= 1.5 and 0.9 * 1.2 <= base.plant_params.d <= 1.1 * 1.2
        ratio = base.plant_damping / np.array([2.0, 1.0])
        assert ratio[0] == pytest.approx(ratio[1]) and 0.5 <= ratio[0] <= 1.5
        assert base.nominal_params == RobotParams()
    assert len(set(masses)) == 5


def test_vector_sampling_gives_per_robot_arrays():
    params, damping = perturbations.sample_plant(
        np.random.default_rng(0), RobotParams(), np.array([1.0, 2.0]), {"m": (0.5, 2.0), "damping": (0.5, 2.0)}, 7
    )
    assert np.shape(params.m) == (7,) and damping.shape == (7, 2) and params.I == RobotParams().I
    np.testing.assert_allclose(damping[:, 1], 2 * damping[:, 0])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"observation_noise": -1.0}, "observation_noise"),
        ({"observation_noise": np.ones(3)}, "observation_noise"),
        ({"control_delay": -1}, "control_delay"),
        ({"control_delay": 0.5}, "control_delay"),
        ({"randomization": {"mass": (0.9, 1.1)}}, "randomization"),
        ({"randomization": {"m": (1.2, 1.1)}}, "randomization"),
        ({"randomization": {"m": (0.0, 1.1)}}, "randomization"),
    ],
)
def test_bad_perturbation_arguments_raise_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        gym.make(TRACK, **kwargs)


@pytest.mark.parametrize("task", ["stabilize", "track"])
@pytest.mark.parametrize("scenario", scenario_names())
def test_every_scenario_builds_and_steps(task, scenario):
    env = make_env(task, scenario)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and np.isfinite(reward)


def test_scenario_registry_errors_and_dicts():
    assert scenario_kwargs("track", {"damping": 3.0}) == {"damping": 3.0}
    with pytest.raises(ValueError, match="scenario"):
        scenario_kwargs("track", "windy")
    with pytest.raises(ValueError, match="task"):
        scenario_kwargs("fly", "nominal")
    combined = scenario_kwargs("track", "combined")
    assert combined["control_delay"] == 1 and combined["params"] != combined["nominal_params"]


def test_control_delay_range_draws_one_delay_per_episode_and_applies_it():
    env = gym.make(TRACK, control_delay=(0, 2))
    drawn = set()
    for seed in range(12):
        env.reset(seed=seed)
        delay = int(env.unwrapped._action_delay.delays)
        drawn.add(delay)
        commanded = [np.array([0.1 * (k + 1), 0.0]) for k in range(5)]
        applied = [env.unwrapped._action_delay.push(a) for a in commanded]
        for k in range(5):
            expected = commanded[k - delay] if k >= delay else np.zeros(2)
            np.testing.assert_array_equal(applied[k], expected)
    assert drawn == {0, 1, 2}
    # A fixed delay draws nothing: the same starts as without a delay.
    plain, fixed = gym.make(TRACK), gym.make(TRACK, control_delay=1)
    np.testing.assert_array_equal(plain.reset(seed=4)[0], fixed.reset(seed=4)[0])
    with pytest.raises(ValueError, match="control_delay"):
        gym.make(TRACK, control_delay=(2, 1))


def test_vector_env_draws_the_single_env_delays():
    vector = gym.make_vec(TRACK, num_envs=6, vectorization_mode="vector_entry_point", control_delay=(0, 2))
    vector.reset(seed=20)
    singles = []
    for i in range(6):
        env = gym.make(TRACK, control_delay=(0, 2))
        env.reset(seed=20 + i)
        singles.append(int(env.unwrapped._action_delay.delays))
    np.testing.assert_array_equal(vector.unwrapped._action_delay.delays, singles)
