"""The single-robot Gymnasium envs: public checkers, seeding, errors, failure flags and rendering."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import pbc_envs  # noqa: F401 - registers the envs
from baselines import PBCStabilizer
from pbc_envs.dynamics import RobotParams

ENV_IDS = ["pbc_envs/DiffDriveStabilize-v2", "pbc_envs/DiffDriveTrack-v2"]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env_without_warnings(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env_without_warnings(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True)
    assert [str(w.message) for w in caught] == []


def rollout(env_id, seed, steps=300):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    trajectory = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        trajectory.append(np.append(obs, reward))
        if terminated or truncated:
            obs, _ = env.reset()
    return trajectory


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_rollout_different_seed_differs(env_id):
    first, second, other = rollout(env_id, 3), rollout(env_id, 3), rollout(env_id, 4)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0], other[0])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_state_option_and_info(env_id):
    env = gym.make(env_id)
    state = [0.5, -0.25, 0.3, 0.1, -0.2]
    obs, info = env.reset(seed=0, options={"state": state})
    np.testing.assert_array_equal(info["state"], state)
    assert info["state"].dtype == np.float64 and info["time"] == 0.0
    assert info["energy"] == pytest.approx(0.5 * (33.0 * 0.1**2 + 24.68 * 0.2**2))
    np.testing.assert_allclose(obs[:6], [0.5, -0.25, np.cos(0.3), np.sin(0.3), 0.1, -0.2], rtol=1e-6)
    _, _, _, _, info = env.step(np.zeros(2, np.float32))
    assert info["time"] == pytest.approx(0.05)
    with pytest.raises(ValueError, match=r"options\['state'\] must have shape \(5,\)"):
        env.reset(options={"state": [0.0, 0.0]})
    with pytest.raises(ValueError, match="only 'state'"):
        env.reset(options={"sate": state})


def test_track_info_has_reference_and_errors():
    env = gym.make("pbc_envs/DiffDriveTrack-v2")
    _, info = env.reset(seed=0, options={"state": [0.0, 0.0, 0.0, 0.0, 0.0]})
    np.testing.assert_allclose(info["reference"], [1.0, 0.0, 0.0])
    assert info["tracking_error"] == pytest.approx(1.0)
    assert set(info) >= {"reference_velocity", "heading_error", "reference_out_of_arena"}


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    ("action", "message"),
    [([np.nan, 0.0], "finite"), ([np.inf, 0.0], "finite"), ([0.0, 0.0, 0.0], r"shape \(2,\)"), ("go", "numeric")],
)
def test_bad_actions_raise(env_id, action, message):
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_unknown_kwarg_is_a_type_error(env_id):
    with pytest.raises(TypeError, match="dtt"):
        gym.make(env_id, dtt=0.01)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"dt": 0.0}, "dt"),
        ({"dt": -1.0}, "dt"),
        ({"substeps": 0}, "substeps"),
        ({"substeps": 1.5}, "substeps"),
        ({"action_limits": (0.0, 1.0)}, "action_limits"),
        ({"arena_size": -1.0}, "arena_size"),
        ({"damping": -0.1}, "damping"),
        ({"init_position_range": -1.0}, "init_position_range"),
        ({"render_mode": "ascii"}, "render_mode"),
    ],
)
def test_invalid_arguments_name_the_field(kwargs, field):
    # The class itself: gym.make would first warn about an unknown render_mode, then call the same constructor.
    with pytest.raises(ValueError, match=field):
        pbc_envs.DiffDriveStabilizeEnv(**kwargs)


def test_invalid_params_name_the_field():
    with pytest.raises(ValueError, match="RobotParams.m must be > 0"):
        gym.make("pbc_envs/DiffDriveStabilize-v2", params=RobotParams(m=0.0))
    with pytest.raises(TypeError, match="nominal_params"):
        gym.make("pbc_envs/DiffDriveTrack-v2", nominal_params={"m": 1.0})


def test_leaving_the_arena_terminates_with_flag():
    env = gym.make("pbc_envs/DiffDriveStabilize-v2", arena_size=1.0)
    env.reset(seed=0, options={"state": [0.95, 0.0, 0.0, 2.0, 0.0]})
    _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert terminated and not truncated and info["out_of_arena"] and not info["diverged"]
    assert reward == 0.0  # a failing step earns nothing and forfeits the rest (reward v2)


def test_non_finite_state_terminates_with_flag_and_finite_observation():
    # Absurd actuator limits overflow the RK4 step to inf/NaN (the step is one compiled kernel, not patchable).
    env = gym.make("pbc_envs/DiffDriveStabilize-v2", action_limits=(1e308, 1e308))
    env.reset(seed=0, options={"state": [0.5, 0.5, 0.0, 0.0, 0.0]})
    obs, reward, terminated, _, info = env.step(np.ones(2, np.float32))
    assert terminated and info["diverged"]
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    np.testing.assert_array_equal(info["state"], [0.5, 0.5, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("dt", [0.05, 0.2])
def test_episodes_end_after_60_seconds_at_any_dt(dt):
    env = gym.make("pbc_envs/DiffDriveStabilize-v2", dt=dt)
    env.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        _, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        assert not terminated
        if truncated:
            break
    assert steps == round(pbc_envs.EPISODE_SECONDS / dt) and info["time"] == pytest.approx(pbc_envs.EPISODE_SECONDS)


def test_out_of_range_actions_are_clipped():
    first = gym.make("pbc_envs/DiffDriveStabilize-v2")
    second = gym.make("pbc_envs/DiffDriveStabilize-v2")
    first.reset(seed=1)
    second.reset(seed=1)
    np.testing.assert_array_equal(first.step(np.array([5.0, -3.0]))[0], second.step(np.array([1.0, -1.0]))[0])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_rgb_array_render_is_headless(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.shape == (500, 500, 3) and frame.dtype == np.uint8
    assert frame.min() < 100  # the robot is drawn
    env.close()


def test_contract_example():
    env = gym.make("pbc_envs/DiffDriveStabilize-v2", dt=0.01)
    obs, info = env.reset(seed=0, options={"state": [1.0, 1.0, 0.785398, 0.0, 0.0]})
    policy = PBCStabilizer.for_env(env)
    action, _ = policy.predict(obs, deterministic=True)
    assert isinstance(policy.storage_function(obs), float)
    obs, reward, terminated, truncated, info = env.step(action)
    assert not terminated and info["time"] == pytest.approx(0.01)


def test_a_one_element_limit_is_not_broadcast():
    with pytest.raises(ValueError, match=r"action_limits must be a number or two numbers"):
        pbc_envs.DiffDriveStabilizeEnv(action_limits=(100.0,))
    assert list(pbc_envs.DiffDriveStabilizeEnv(action_limits=80.0).action_limits) == [80.0, 80.0]
