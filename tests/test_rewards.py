"""Reward (v2), failure forfeit and observation of the envs, by value against their documented formulas."""

import gymnasium as gym
import numpy as np
import pytest

import pbc_envs
from baselines import PBCStabilizer, PBCTracker
from pbc_envs import tasks
from pbc_envs.robot_tasks import COST_BOUND

TRACK, STABILIZE = "pbc_envs/DiffDriveTrack-v2", "pbc_envs/DiffDriveStabilize-v2"
PAPER_STARTS = {TRACK: [0.0, 0.0, 0.0, 0.0, 0.0], STABILIZE: [1.0, 1.0, np.pi / 4, 0.0, 0.0]}
POLICIES = {TRACK: PBCTracker, STABILIZE: PBCStabilizer}


def documented_reward(state, target, action, heading_weight=1.0, effort_weight=0.01, bound=10.0):
    """r = 1 − tanh(c / b), c = |p − p_d|² + 2 w_θ (1 − cos(θ − θ_d)) + w_u |a|² (the class docstrings)."""
    cost = (state[0] - target[0]) ** 2 + (state[1] - target[1]) ** 2
    cost += 2.0 * heading_weight * (1.0 - np.cos(state[2] - target[2])) + effort_weight * np.sum(np.square(action))
    return 1.0 - np.tanh(cost / bound)


def test_defaults_are_the_documented_ones():
    assert COST_BOUND == 10.0 and pbc_envs.EPISODE_SECONDS == 60.0
    config = gym.make(TRACK).unwrapped.config
    assert (config.heading_weight, config.effort_weight, config.cost_bound) == (1.0, 0.01, 10.0)
    assert config.episode_steps == 1200


@pytest.mark.parametrize("env_id", [TRACK, STABILIZE])
@pytest.mark.parametrize(
    "weights", [{}, {"heading_weight": 2.5, "effort_weight": 0.3, "cost_bound": 4.0}], ids=["default", "custom"]
)
def test_step_reward_matches_the_formula(env_id, weights):
    env = gym.make(env_id, **weights)
    rng = np.random.default_rng(1)
    obs, info = env.reset(seed=3)
    for _ in range(40):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        obs, reward, terminated, _, info = env.step(action)
        target = info.get("reference", np.zeros(3))
        expected = documented_reward(
            info["state"],
            target,
            action.astype(np.float64),
            weights.get("heading_weight", 1.0),
            weights.get("effort_weight", 0.01),
            weights.get("cost_bound", 10.0),
        )
        assert not terminated
        assert reward == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_reward_is_bounded_and_nearly_one_minus_the_scaled_cost_near_the_target():
    bound = 10.0
    costs = np.array([1e-4, 0.1, 5.0, 100.0, 1e6])
    rewards = tasks.reward_components(np.sqrt(costs), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.01, bound)
    assert np.all(rewards >= 0.0) and np.all(rewards <= tasks.REWARD_BOUND) and np.all(np.diff(rewards[:4]) < 0)
    np.testing.assert_allclose(1.0 - rewards[:2], costs[:2] / bound, rtol=1e-4)  # tanh(c/b) = c/b + O((c/b)³)
    assert rewards[-1] == pytest.approx(0.0, abs=1e-12)


def test_failure_earns_nothing_and_forfeits_the_remaining_steps():
    env = gym.make(STABILIZE)
    env.reset(seed=0, options={"state": [9.9, 0.0, 0.0, 5.0, 0.0]})
    rewards = []
    while True:
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated and info["out_of_arena"] and not truncated
    assert rewards[-1] == 0.0 and len(rewards) < 1200
    np.testing.assert_array_equal(
        tasks.forfeit_on_failure(np.array([0.5, 0.25, np.nan]), np.array([True, False, True])), [0.0, 0.25, 0.0]
    )


@pytest.mark.parametrize("env_id", [TRACK, STABILIZE])
def test_no_step_is_worth_more_than_the_per_step_bound(env_id):
    """Random, full-throttle and diverging episodes, single and vector env: every reward in [0, 1]."""
    rng = np.random.default_rng(0)
    env = gym.make(env_id)
    seen = []
    for episode in range(6):
        env.reset(seed=episode)
        for _ in range(400):
            action = rng.uniform(-1, 1, 2).astype(np.float32) if episode % 2 else np.array([1.0, 1.0], np.float32)
            _, reward, terminated, truncated, _ = env.step(action)
            seen.append(reward)
            if terminated or truncated:
                break
    envs = gym.make_vec(env_id, num_envs=32, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    for _ in range(300):
        _, rewards, _, _, _ = envs.step(rng.uniform(-1, 1, (32, 2)).astype(np.float32))
        seen.extend(rewards.tolist())
    seen = np.asarray(seen)
    assert np.isfinite(seen).all() and seen.min() >= 0.0 and seen.max() <= tasks.REWARD_BOUND
    assert np.abs(np.diff(seen)).max() <= tasks.REWARD_BOUND  # no spike: a failing step only drops to 0


def _episode_return(env_id, act, gamma):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0, options={"state": PAPER_STARTS[env_id]})
    policy = POLICIES[env_id].for_env(env)
    total, discount = 0.0, 1.0
    while True:
        obs, reward, terminated, truncated, _ = env.step(act(policy, obs))
        total += discount * reward
        discount *= gamma
        if terminated or truncated:
            return total, terminated


DRIVE_OFF = {
    "full-throttle": np.array([1.0, 0.0], np.float32),
    "full-reverse": np.array([-1.0, 0.0], np.float32),
    "spinning": np.array([0.0, 1.0], np.float32),
}


@pytest.mark.parametrize("env_id", [TRACK, STABILIZE])
@pytest.mark.parametrize("gamma", [1.0, 0.99])
def test_driving_off_returns_less_than_the_zero_action_and_the_pbc(env_id, gamma):
    zero, zero_failed = _episode_return(env_id, lambda policy, obs: np.zeros(2, np.float32), gamma)
    pbc, pbc_failed = _episode_return(env_id, lambda policy, obs: policy.predict(obs)[0], gamma)
    assert not zero_failed and not pbc_failed
    for name, action in DRIVE_OFF.items():
        off, failed = _episode_return(env_id, lambda policy, obs, a=action: a, gamma)
        assert failed, name
        assert off < zero and off < pbc, (name, off, zero, pbc)


def test_track_observation_errors_match_their_definition():
    env = gym.make(TRACK)
    obs, info = env.reset(seed=5)
    for _ in range(30):
        obs, _, _, _, info = env.step(np.array([0.3, -0.2], np.float32))
    x, y, theta, v, omega = info["state"]
    x_d, y_d, theta_d = info["reference"]
    v_d, omega_d = info["reference_velocity"]
    rotation = np.array([[np.cos(theta_d), np.sin(theta_d)], [-np.sin(theta_d), np.cos(theta_d)]])
    expected = [*(rotation @ [x - x_d, y - y_d]), np.sin(theta - theta_d), np.cos(theta - theta_d), v - v_d]
    expected.append(omega - omega_d)
    np.testing.assert_allclose(obs[14:], expected, atol=1e-6)
    np.testing.assert_allclose(obs[:6], [x, y, np.cos(theta), np.sin(theta), v, omega], atol=1e-6)
    low, high = tasks.track_observation_bounds(10.0, (10.0, 10.0), 0.05)
    np.testing.assert_array_equal(env.observation_space.high, high)
    np.testing.assert_array_equal(high[14:], [30.0, 30.0, 1.0, 1.0, 20.0, 20.0])


@pytest.mark.parametrize("gains", ["paper", "tuned"])
def test_no_stabilizer_start_in_the_initial_range_leaves_the_arena(gains):
    """The law is smooth on the circle: seeded starts over x, y ∈ ±2 m, θ ∈ ±π (the env's range), plus the corners
    of that range and headings next to ±π, all stay inside for the 60 s episode."""
    starts = [[sx * 2.0, sy * 2.0, st * (np.pi - 1e-3), 0.0, 0.0] for sx in (-1, 1) for sy in (-1, 1) for st in (-1, 1)]
    starts += [[1.0, -1.0, 2.9, 0.0, 0.0], [-0.5, 0.3, -3.1, 0.0, 0.0]]
    n = 96
    envs = gym.make_vec(STABILIZE, num_envs=n, vectorization_mode="vector_entry_point")
    policy = PBCStabilizer.for_env(envs, gains)
    obs, info = envs.reset(seed=0)
    states = info["state"].copy()
    states[: len(starts)] = starts
    obs, info = envs.reset(seed=0, options={"state": states})
    failed = np.zeros(n, bool)
    for _ in range(1200):
        obs, _, terminated, truncated, info = envs.step(policy.predict(obs)[0])
        failed |= terminated
        if truncated.all():
            break
    assert truncated.all() and not failed.any(), np.flatnonzero(failed)
