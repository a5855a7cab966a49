"""Native vector envs, batched policies, the numba/NumPy paths and the SB3 bridge."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode

import pbc_envs  # noqa: F401 - registers the envs
from baselines import PBCStabilizer, PBCTracker
from pbc_envs import _kernels, dynamics
from pbc_envs.robot_tasks import RobotTaskConfig
from pbc_envs.vector import DiffDriveVectorEnv

TASKS = [("pbc_envs/DiffDriveStabilize-v2", PBCStabilizer), ("pbc_envs/DiffDriveTrack-v2", PBCTracker)]
PERTURBED = {"observation_noise": 0.01, "control_delay": 2, "randomization": {"m": (0.8, 1.2), "damping": (0.5, 1.5)}}


def make_vec(env_id: str, num_envs: int, **kwargs) -> gym.vector.VectorEnv:
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)


def noisy_policy_actions(policy, observation, rng):
    return np.clip(policy.predict(observation)[0] + rng.normal(0.0, 0.4, observation.shape[:-1] + (2,)), -1, 1)


ENDINGS = {"terminated": {"velocity_limits": (0.3, 1.0)}, "truncated": {}}


@pytest.mark.parametrize("ending", sorted(ENDINGS))
@pytest.mark.parametrize("extra", [{}, {"damping": 0.5, **PERTURBED}], ids=["default", "perturbed"])
@pytest.mark.parametrize("env_id,policy_class", TASKS)
def test_one_env_reproduces_the_single_env_through_autoresets(env_id, policy_class, extra, ending):
    kwargs = {"max_episode_steps": 50, **ENDINGS[ending], **extra}
    single = gym.make(env_id, **kwargs)
    vector = make_vec(env_id, 1, **kwargs)
    policy = policy_class.for_env(single)
    rng = np.random.default_rng(1)
    obs, info = single.reset(seed=7)
    vobs, vinfo = vector.reset(seed=7)
    np.testing.assert_array_equal(vobs[0], obs)
    np.testing.assert_array_equal(vinfo["state"][0], info["state"])
    episode_ends = {"terminated": 0, "truncated": 0}
    for _ in range(300):
        action = noisy_policy_actions(policy, obs, rng).astype(np.float32)
        obs, reward, terminated, truncated, info = single.step(action)
        vobs, vreward, vterminated, vtruncated, vinfo = vector.step(action[None])
        np.testing.assert_array_equal(vobs[0], obs)
        assert (vreward[0], vterminated[0], vtruncated[0]) == (reward, terminated, truncated)
        assert {key for key in vinfo if not key.startswith("_")} == set(info)
        for key, value in info.items():  # every entry, as the single env's one-robot path builds it
            np.testing.assert_array_equal(vinfo[key][0], value, err_msg=key)
            assert isinstance(value, np.ndarray) or type(value) in (float, bool), (key, type(value))
        if terminated or truncated:
            episode_ends["terminated" if terminated else "truncated"] += 1
            obs, info = single.reset()
            vobs, vreward, vterminated, vtruncated, vinfo = vector.step(action[None])  # NEXT_STEP autoreset
            np.testing.assert_array_equal(vobs[0], obs)
            assert vreward[0] == 0.0 and not vterminated[0] and not vtruncated[0]
            np.testing.assert_array_equal(vinfo["state"][0], info["state"])
    assert episode_ends[ending] >= 2, episode_ends


@pytest.mark.parametrize("env_id,policy_class", TASKS)
def test_native_vector_env_equals_gymnasium_sync_vector_env(env_id, policy_class):
    # Gymnasium's own SyncVectorEnv (NEXT_STEP autoreset, env i seeded seed + i) is the reference semantics.
    native = make_vec(env_id, 4, arena_size=3.0, max_episode_steps=40)
    sync = gym.make_vec(env_id, num_envs=4, vectorization_mode="sync", arena_size=3.0, max_episode_steps=40)
    assert native.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert sync.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert native.observation_space == sync.observation_space and native.action_space == sync.action_space
    policy = policy_class.for_env(native)
    rng = np.random.default_rng(0)
    obs, _ = native.reset(seed=11)
    sync_obs, _ = sync.reset(seed=11)
    for _ in range(120):
        assert native.observation_space.contains(obs)
        np.testing.assert_allclose(obs, sync_obs, rtol=0, atol=1e-6)
        actions = noisy_policy_actions(policy, obs, rng).astype(np.float32)
        obs, reward, terminated, truncated, info = native.step(actions)
        sync_obs, sync_reward, sync_terminated, sync_truncated, sync_info = sync.step(actions)
        np.testing.assert_allclose(reward, sync_reward, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(terminated, sync_terminated)
        np.testing.assert_array_equal(truncated, sync_truncated)
        np.testing.assert_allclose(info["state"], sync_info["state"], rtol=1e-12, atol=1e-12)
        assert set(sync_info) <= set(info)
        assert reward.dtype == np.float64 and terminated.dtype == np.bool_ and obs.dtype == np.float32


@pytest.mark.parametrize("env_id,_", TASKS)
def test_vector_env_is_deterministic_per_seed(env_id, _):
    def rollout(seed):
        env = make_vec(env_id, 8, max_episode_steps=30, **PERTURBED)
        env.action_space.seed(seed)
        observations = [env.reset(seed=seed)[0]]
        for _ in range(70):
            observations.append(env.step(env.action_space.sample())[0])
        return np.stack(observations)

    assert data_equivalence(rollout(3), rollout(3), exact=True)
    assert not np.array_equal(rollout(3), rollout(4))


def test_vector_env_api_checks():
    env = make_vec("pbc_envs/DiffDriveTrack-v2", 3)
    assert isinstance(env.unwrapped, DiffDriveVectorEnv) and env.num_envs == 3
    assert env.spec.id == "pbc_envs/DiffDriveTrack-v2" and env.unwrapped.max_episode_steps == 1200
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((3, 2), np.float32))
    obs, info = env.reset(seed=0, options={"state": [0.0, 0.0, 0.0, 0.0, 0.0]})
    assert obs.shape == (3, 20) and all(value.shape[0] == 3 for value in info.values())
    assert info["_state"].all()
    first = obs.copy()
    obs, *_ = env.step(np.zeros((3, 2), np.float32))
    assert not np.shares_memory(obs, first)
    partial, _ = env.reset(options={"reset_mask": np.array([True, False, False]), "state": np.zeros(5)})
    np.testing.assert_array_equal(partial[0], first[0])
    np.testing.assert_array_equal(partial[1:], obs[1:])
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match="num_envs"):
        make_vec("pbc_envs/DiffDriveTrack-v2", 0)
    with pytest.raises(TypeError):
        make_vec("pbc_envs/DiffDriveTrack-v2", 2, not_an_argument=1)
    with pytest.raises(ValueError, match="arena_size"):
        make_vec("pbc_envs/DiffDriveTrack-v2", 2, arena_size=-1.0)
    # The vector-env wrappers of Gymnasium work on it.
    wrapped = gym.wrappers.vector.RecordEpisodeStatistics(make_vec("pbc_envs/DiffDriveStabilize-v2", 2))
    wrapped.reset(seed=0)
    for _ in range(1200):
        _, _, _, truncated, info = wrapped.step(np.zeros((2, 2), np.float32))
    assert truncated.all() and np.all(info["episode"]["l"] == 1200)


@pytest.mark.parametrize("env_id,policy_class", TASKS)
def test_batched_predict_equals_row_by_row(env_id, policy_class):
    env = make_vec(env_id, 256, init_velocity_range=1.0)
    policy = policy_class.for_env(env)
    obs, _ = env.reset(seed=5)
    for _ in range(3):
        batched = policy.predict(obs, deterministic=True)[0]
        rows = np.stack([policy.predict(row, deterministic=True)[0] for row in obs])
        assert batched.shape == (256, 2) and batched.dtype == np.float32
        np.testing.assert_array_equal(batched, rows)
        obs, *_ = env.step(batched)


@pytest.mark.parametrize("env_id,policy_class", TASKS)
def test_numba_and_numpy_paths_agree(env_id, policy_class, monkeypatch):
    def rollout():
        env = gym.make(env_id, damping=0.3, **PERTURBED)
        policy = policy_class.for_env(env)
        obs, _ = env.reset(seed=2)
        trajectory = [obs]
        for _ in range(150):
            obs, reward, terminated, truncated, info = env.step(policy.predict(obs)[0])
            trajectory.append(np.concatenate([obs, [reward, info["energy"]], info["state"]]))
        return np.concatenate(trajectory)

    compiled = rollout()
    monkeypatch.setattr(_kernels, "NUMBA_ENABLED", False)
    numpy_path = rollout()
    # float32 observations differ by at most one rounding of the float64 features (measured 0 here)
    np.testing.assert_allclose(numpy_path, compiled, rtol=1e-6, atol=1e-7)


def test_fused_step_paths_agree_with_rk4_step(monkeypatch):
    # The fused kernel (compiled row loop and NumPy path) integrates exactly what dynamics.rk4_step does.
    rng = np.random.default_rng(0)
    states, actions = rng.normal(size=(64, 5)), rng.uniform(-1, 1, size=(64, 2))
    config = RobotTaskConfig(substeps=3, damping=(0.2, 0.4))
    expected = dynamics.rk4_step(states, actions * config.action_limits, config.params, 0.05, 3, config.damping)
    compiled = config.transition(states, actions, actions, np.zeros((64, 3)))
    monkeypatch.setattr(_kernels, "NUMBA_ENABLED", False)
    numpy_path = config.transition(states, actions, actions, np.zeros((64, 3)))
    for a, b in zip(compiled, numpy_path, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(compiled[0], expected, rtol=1e-14, atol=1e-14)


def test_sb3_bridge_with_vec_normalize_and_vec_monitor():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from pbc_envs.sb3 import SB3VecEnvAdapter

    adapter = SB3VecEnvAdapter(make_vec("pbc_envs/DiffDriveTrack-v2", 8, max_episode_steps=25), info_keys=("time",))
    env = VecNormalize(VecMonitor(adapter), gamma=0.99)
    env.seed(0)
    obs = env.reset()
    assert obs.shape == (8, 20)
    episodes = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for step in range(60):
            obs, rewards, dones, infos = env.step(np.zeros((8, 2), np.float32))
            assert obs.shape == (8, 20) and rewards.shape == (8,) and dones.dtype == np.bool_
            if dones.any():
                assert step in (24, 49)
                for info in infos:
                    assert info["TimeLimit.truncated"] and info["terminal_observation"].shape == (20,)
                    episodes.append(info["episode"])
                # SB3 semantics: the returned observation is the new episode's first (time 0).
                raw = env.get_original_obs()
                np.testing.assert_allclose(raw[:, 6:8], np.tile([1.0, 0.0], (8, 1)), atol=1e-6)
            else:
                assert all(info["time"] > 0 for info in infos)
    assert [warning.message for warning in caught] == []
    assert len(episodes) == 16 and all(episode["l"] == 25 for episode in episodes)
    assert np.isfinite(env.obs_rms.mean).all() and env.obs_rms.count > 400


@pytest.mark.slow
def test_ppo_trains_a_few_thousand_steps_on_64_envs():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from pbc_envs.sb3 import SB3VecEnvAdapter

    env = VecNormalize(VecMonitor(SB3VecEnvAdapter(make_vec("pbc_envs/DiffDriveStabilize-v2", 64))))
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=512, n_epochs=2, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=4096)
    assert model.num_timesteps >= 4096
    actions, _ = model.predict(env.reset(), deterministic=True)
    assert actions.shape == (64, 2) and np.all(np.abs(actions) <= 1.0)


def test_sb3_adapter_passes_reset_options_on():
    from pbc_envs.sb3 import SB3VecEnvAdapter

    adapter = SB3VecEnvAdapter(
        gym.make_vec("pbc_envs/DiffDriveStabilize-v2", num_envs=2, vectorization_mode="vector_entry_point")
    )
    adapter.set_options({"state": [1.0, -1.0, 0.0, 0.0, 0.0]})
    np.testing.assert_allclose(adapter.reset()[:, :2], [[1.0, -1.0], [1.0, -1.0]])


@pytest.mark.parametrize("persistent", [False, True])
def test_row_generators_draw_what_each_rows_own_generator_draws(persistent):
    """Kept as states, leased to pooled generators: nested leases and repeated rows still draw each row's own
    stream (np_random(seed)), as the Generator objects themselves would."""
    from gymnasium.utils import seeding

    from pbc_envs.vector import RowGenerators

    rows = RowGenerators([5, 6, None], persistent=persistent)
    own = [seeding.np_random(5)[0], seeding.np_random(6)[0]]
    with rows.lease([0]) as (first,):
        drawn = [first.random()]
        with rows.lease([1, 1]) as (second, again):
            assert second is again and second is not first
            drawn += [second.normal(), again.normal()]
        drawn.append(first.integers(0, 1 << 40))
    with rows.lease(range(2)) as (zero, one):
        drawn += [zero.uniform(-1, 1), one.random()]
    expected = [own[0].random(), own[1].normal(), own[1].normal(), own[0].integers(0, 1 << 40)]
    expected += [own[0].uniform(-1, 1), own[1].random()]
    assert drawn == expected
    assert len(rows) == 3
