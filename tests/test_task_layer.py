"""The task layer (pbc_envs.robot_tasks) by value, and the formation env's perturbations through it."""

from __future__ import annotations

import numpy as np
import pytest
from test_rewards import documented_reward

from baselines import PBCFormation
from pbc_envs import formation_v0
from pbc_envs.robot_tasks import StabilizeTask, TrackTask

WEIGHTS = {"heading_weight": 2.5, "effort_weight": 0.3, "cost_bound": 4.0, "arena_size": 3.0}
TASKS = {"stabilize": StabilizeTask, "track": TrackTask}


@pytest.mark.parametrize("name", sorted(TASKS))
def test_reward_and_terminal_are_the_documented_formulas(name):
    task = TASKS[name](velocity_limits=(2.0, 3.0), **WEIGHTS)
    rng = np.random.default_rng(0)
    states = rng.uniform(-4, 4, (200, 5))
    targets, actions = rng.uniform(-2, 2, (200, 3)), rng.uniform(-1, 1, (200, 2))
    expected = [documented_reward(s, t, a, 2.5, 0.3, 4.0) for s, t, a in zip(states, targets, actions, strict=True)]
    np.testing.assert_allclose(task.reward(states, targets, actions), expected, rtol=1e-13)
    outside = np.max(np.abs(states[:, :2]), axis=1) > 3.0
    too_fast = (np.abs(states[:, 3]) > 2.0) | (np.abs(states[:, 4]) > 3.0)
    np.testing.assert_array_equal(task.terminal(states), outside | too_fast)
    states[0, 2] = np.nan
    assert task.terminal(states)[0]


@pytest.mark.parametrize("name", sorted(TASKS))
def test_fused_step_evaluates_the_same_reward_and_terminal(name):
    task = TASKS[name](**WEIGHTS)
    rng = np.random.default_rng(1)
    states = np.concatenate([rng.uniform(-2.99, 2.99, (64, 3)), rng.uniform(-3, 3, (64, 2))], axis=1)
    commanded = rng.uniform(-1.2, 1.2, (64, 2))
    applied = rng.uniform(-1, 1, (64, 2))  # as under a control delay: the plant gets another action
    steps = np.full(64, 7)
    new_states, rewards, flags, energies, truncated = task.step(
        states, applied, commanded, steps, task.config.transition_coefficients
    )
    terminal = task.terminal(new_states)
    np.testing.assert_array_equal(flags[:, 0], terminal)
    expected = task.reward(new_states, task.targets(steps), np.clip(commanded, -1, 1))
    expected[terminal] = 0.0  # a failing step earns nothing (reward v2)
    np.testing.assert_allclose(rewards, expected, rtol=1e-13, atol=1e-12)
    assert terminal.any() and not terminal.all() and not truncated.any()
    np.testing.assert_allclose(energies, 0.5 * (33.0 * new_states[:, 3] ** 2 + 24.68 * new_states[:, 4] ** 2))


@pytest.mark.parametrize("name", sorted(TASKS))
def test_one_robot_step_is_row_for_row_the_batched_step(name):
    """The single env's hot path (``step_one``, ``observation_one``, ``step_info_one``) equals the batched methods
    bit for bit, diverged, failing, truncated and ordinary rows alike."""
    task = TASKS[name](**WEIGHTS)
    rng = np.random.default_rng(2)
    states = np.concatenate([rng.uniform(-2.99, 2.99, (64, 3)), rng.uniform(-3, 3, (64, 2))], axis=1)
    states[0, 3] = 1e300  # diverges
    commanded, applied = rng.uniform(-1.2, 1.2, (64, 2)), rng.uniform(-1, 1, (64, 2))
    coefficients = task.config.transition_coefficients
    steps = np.concatenate([np.full(63, 7), [task.config.episode_steps]])
    batched = task.step(states, applied, commanded, steps, coefficients)
    infos = task.step_info(batched[0], steps, batched[3], batched[2])
    observations = task.observation(batched[0], steps, [None] * 64)
    for row in range(64):
        state, reward, terminated, truncated, flags, energy = task.step_one(
            states[row], applied[row], commanded[row], int(steps[row]), coefficients
        )
        np.testing.assert_array_equal(state, batched[0][row])
        assert (reward, terminated, truncated, energy) == (
            batched[1][row],
            batched[2][row, 0],
            batched[4][row],
            batched[3][row],
        )
        assert flags == tuple(batched[2][row, 1:])
        np.testing.assert_array_equal(task.observation_one(state, int(steps[row]), None), observations[row])
        info = task.step_info_one(state, int(steps[row]), energy, flags)
        assert set(info) == set(infos)
        for key, value in info.items():
            np.testing.assert_array_equal(value, infos[key][row], err_msg=key)
    assert batched[2][0, 1] and batched[4][-1] and batched[2][:, 0].any()


def test_wrap_angle_on_floats_is_the_array_form_bit_for_bit():
    from pbc_envs.tasks import wrap_angle

    angles = np.concatenate([np.random.default_rng(3).uniform(-30, 30, 20000), [np.pi, -np.pi, 0.0, -0.0, 7 * np.pi]])
    floats = np.array([wrap_angle(float(a)) for a in angles])
    assert all(type(wrap_angle(float(a))) is float for a in angles[:10])
    np.testing.assert_array_equal(floats, wrap_angle(angles))
    np.testing.assert_array_equal(np.signbit(floats), np.signbit(wrap_angle(angles)))


def test_pose_errors_are_numpys_hypot_and_wrap_angle_bit_for_bit():
    from pbc_envs._kernels import pose_errors
    from pbc_envs.tasks import wrap_angle

    rng = np.random.default_rng(4)
    states = rng.normal(size=(20000, 5)) * [3.0, 3.0, 10.0, 1.0, 1.0]
    targets = rng.normal(size=(20000, 3)) * [3.0, 3.0, 10.0]
    targets[:5] = states[:5, :3]  # zero errors
    states[5, 2], targets[5, 2] = np.pi, 0.0
    distance, heading = pose_errors(states, targets)
    np.testing.assert_array_equal(distance, np.hypot(states[:, 0] - targets[:, 0], states[:, 1] - targets[:, 1]))
    expected = wrap_angle(states[:, 2] - targets[:, 2])
    np.testing.assert_array_equal(heading, expected)
    np.testing.assert_array_equal(np.signbit(heading), np.signbit(expected))


def test_a_typo_in_any_task_argument_is_refused():
    for factory in (StabilizeTask, TrackTask, formation_v0.parallel_env):
        with pytest.raises(TypeError, match="observation_nosie"):
            factory(observation_nosie=0.1)


def _rollout(**kwargs):
    env = formation_v0.parallel_env(mode="track", **kwargs)
    policy = PBCFormation.for_env(env)
    observations, _ = env.reset(seed=3)
    record = [np.concatenate(list(observations.values()))]
    states = [env.states.copy()]
    for _ in range(30):
        observations, *_ = env.step(policy.act(observations))
        record.append(np.concatenate(list(observations.values())))
        states.append(env.states.copy())
    return np.array(record), np.array(states), env


def test_formation_observation_noise_has_the_single_env_meaning():
    clean, clean_states, _ = _rollout()
    noisy, noisy_states, env = _rollout(observation_noise=0.05)
    again, _, _ = _rollout(observation_noise=0.05)
    np.testing.assert_array_equal(noisy, again)  # seeded
    np.testing.assert_array_equal(noisy_states[0], clean_states[0])  # noise is drawn after the starts
    own = env.task.obs_dim
    difference = noisy[0] - clean[0]
    leader, followers = difference[:own], difference[own:].reshape(2, -1)
    assert 0.02 < np.std(leader) < 0.08 and np.all(followers[:, own:] == 0.0)  # the leader block is exact
    assert not np.array_equal(noisy_states[-1], clean_states[-1])  # the controllers act on the noisy readings


def test_formation_control_delay_and_randomization():
    _, clean_states, clean_env = _rollout()
    _, delayed_states, _ = _rollout(control_delay=3)
    np.testing.assert_array_equal(delayed_states[0], clean_states[0])
    # the first three steps apply zeros: the robots start at rest and coast
    np.testing.assert_allclose(delayed_states[1:4, :, 3:], 0.0, atol=0.0)
    assert not np.allclose(delayed_states[4], clean_states[4])
    _, random_states, env = _rollout(randomization={"m": (0.5, 2.0)})
    assert env._coefficients.shape == (3, 14) and len(set(env._coefficients[:, 3])) == 3  # one m̃ per robot
    np.testing.assert_array_equal(random_states[0], clean_states[0])  # plants are drawn after the starts
    assert not np.allclose(random_states[-1], clean_states[-1])
    assert clean_env._coefficients is None
