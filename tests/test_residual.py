"""Residual agents: exact PBC reproduction before training, save/load, short training smoke runs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO, SAC, TD3

from agents.registry import load_agent
from agents.residual.agent import ResidualAgent
from agents.residual.envs import ResidualWrapper
from agents.residual.training import ActorBurnIn, zero_init_residual
from baselines import PBCStabilizer, PBCTracker
from pbc_envs.scenarios import make_env

ALGOS = {"sac": SAC, "td3": TD3, "ppo": PPO}


def small() -> dict:
    return {"net_arch": [16, 16]}  # a fresh dict: SB3 adds keys to policy_kwargs in place


def untrained(algo: str, env, seed: int = 0):
    model = ALGOS[algo]("MlpPolicy", env, policy_kwargs=small(), seed=seed, device="cpu")
    return zero_init_residual(model)


@pytest.mark.parametrize("algo", sorted(ALGOS))
@pytest.mark.parametrize(("task", "controller"), [("track", PBCTracker), ("stabilize", PBCStabilizer)])
def test_untrained_residual_reproduces_the_pbc_bit_for_bit(algo, task, controller):
    """A whole 1200-step episode, under the combined scenario (noise and delay included): identical."""
    pbc_env, agent_env = make_env(task, "combined"), make_env(task, "combined")
    wrapper = ResidualWrapper(agent_env)
    agent = ResidualAgent.from_wrapper(untrained(algo, wrapper), wrapper)
    pbc = controller.for_env(pbc_env)
    obs_pbc, _ = pbc_env.reset(seed=3)
    obs_agent, _ = agent_env.reset(seed=3)
    steps = 0
    while True:
        action_pbc, _ = pbc.predict(obs_pbc, deterministic=True)
        action_agent, _ = agent.predict(obs_agent, deterministic=True)
        assert action_agent.dtype == np.float32
        np.testing.assert_array_equal(action_agent, action_pbc)
        obs_pbc, r_pbc, term_pbc, trunc_pbc, info_pbc = pbc_env.step(action_pbc)
        obs_agent, r_agent, term_agent, trunc_agent, info_agent = agent_env.step(action_agent)
        np.testing.assert_array_equal(info_agent["state"], info_pbc["state"])
        assert r_agent == r_pbc
        steps += 1
        if term_pbc or trunc_pbc:
            break
    assert steps == 1200


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_untrained_wrapper_executes_the_base_action(algo):
    wrapper = ResidualWrapper(make_env("track", "heavy"))
    model = untrained(algo, wrapper)
    obs, _ = wrapper.reset(seed=0)
    for _ in range(20):
        residual, _ = model.predict(obs, deterministic=True)
        assert np.all(residual == 0.0)
        obs, _, _, _, info = wrapper.step(residual)
        np.testing.assert_array_equal(info["executed_action"], info["base_action"])
    assert obs.shape == (22,) and wrapper.observation_space.contains(obs)


def test_batched_predict_matches_single():
    wrapper = ResidualWrapper(make_env("track"))
    model = SAC("MlpPolicy", wrapper, policy_kwargs=small(), seed=0, device="cpu")  # not zeroed: nonzero residual
    agent = ResidualAgent.from_wrapper(model, wrapper)
    env = make_env("track")
    observations = np.stack([env.reset(seed=s)[0] for s in range(4)])
    batch, _ = agent.predict(observations, deterministic=True)
    for row, obs in zip(batch, observations, strict=True):
        np.testing.assert_allclose(row, agent.predict(obs, deterministic=True)[0], rtol=0, atol=1e-6)
    assert not np.array_equal(batch, PBCTracker.for_env(env).predict(observations)[0])


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_save_load_gives_identical_deterministic_actions(algo, tmp_path):
    wrapper = ResidualWrapper(make_env("track", "combined"), scale=0.3)
    model = ALGOS[algo]("MlpPolicy", wrapper, policy_kwargs=small(), seed=1, device="cpu")  # random, nonzero weights
    agent = ResidualAgent.from_wrapper(model, wrapper, metadata={"algo": algo, "task": "track"})
    path = agent.save(tmp_path / "agent")
    loaded = load_agent(path)
    assert isinstance(loaded, ResidualAgent) and loaded.scale == 0.3
    env = make_env("track", "noisy")
    observations = np.stack([env.reset(seed=s)[0] for s in range(8)])
    np.testing.assert_array_equal(
        loaded.predict(observations, deterministic=True)[0], agent.predict(observations, deterministic=True)[0]
    )


def test_wrapper_and_burn_in_arguments_are_checked():
    with pytest.raises(ValueError, match="scale"):
        ResidualWrapper(make_env("track"), scale=0.0)
    with pytest.raises(ValueError, match="burn-in"):
        ActorBurnIn(-1)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_burn_in_keeps_the_actor_at_zero(algo):
    wrapper = ResidualWrapper(make_env("track", "combined"))
    kwargs = {"learning_starts": 50, "batch_size": 32} if algo == "sac" else {"n_steps": 64, "batch_size": 32}
    model = zero_init_residual(ALGOS[algo]("MlpPolicy", wrapper, policy_kwargs=small(), seed=0, device="cpu", **kwargs))
    steps = 120 if algo == "sac" else 300  # SAC: 70 gradient steps of the critic (and, unguarded, the actor) each
    model.learn(steps, callback=ActorBurnIn(10_000))
    obs, _ = wrapper.reset(seed=0)
    assert np.all(model.predict(obs, deterministic=True)[0] == 0.0)
    model.learn(steps, callback=ActorBurnIn(0), reset_num_timesteps=False)
    assert np.any(model.predict(obs, deterministic=True)[0] != 0.0)


def test_untrained_shared_follower_residual_reproduces_the_formation_pbc():
    from agents.formation.followers import FollowerResidualVecEnv, act_formation, formation_residual_agent
    from baselines.pbc_formation import PBCFormation
    from pbc_envs import formation_v0

    vec = FollowerResidualVecEnv(n_copies=1, mode="track")
    agent = formation_residual_agent(untrained("ppo", vec), vec)
    env_pbc = formation_v0.parallel_env(mode="track", scripted_leader=PBCTracker())
    env_agent = formation_v0.parallel_env(mode="track", scripted_leader=PBCTracker())
    pbc = PBCFormation.for_env(env_pbc)
    obs_pbc, _ = env_pbc.reset(seed=5)
    obs_agent, _ = env_agent.reset(seed=5)
    state = None
    for _ in range(200):
        actions_pbc, (actions_agent, state) = pbc.act(obs_pbc), act_formation(agent, obs_agent, state)
        for name, action in actions_pbc.items():
            np.testing.assert_array_equal(actions_agent[name], action)
        obs_pbc, *_ = env_pbc.step(actions_pbc)
        obs_agent, *_ = env_agent.step(actions_agent)
    np.testing.assert_array_equal(env_agent.states, env_pbc.states)


@pytest.mark.slow
def test_multi_agent_smoke_training_with_parameter_sharing(tmp_path):
    from agents.formation.followers import FollowerResidualVecEnv, formation_residual_agent

    vec = FollowerResidualVecEnv(n_copies=2, mode="track", max_cycles=100)
    assert vec.num_envs == 4  # 2 formations × 2 followers, one policy
    model = zero_init_residual(PPO("MlpPolicy", vec, n_steps=128, batch_size=64, policy_kwargs=small(), seed=0))
    model.learn(1024)
    agent = formation_residual_agent(model, vec, algo="ppo")
    observations = vec.reset()[:, :-2]
    actions, _ = agent.predict(observations, deterministic=True)
    assert actions.shape == (4, 2) and np.all(np.abs(actions) <= 1.0)
    loaded = load_agent(agent.save(tmp_path / "formation"), env=vec.copies[0])
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], actions)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_pbc_train_smoke(algo, tmp_path):
    from agents.training.pbc_train import main

    argv = ["--algo", algo, "--scenario", "combined", "--timesteps", "300", "--eval-every", "0"]
    argv += ["--eval-episodes", "1", "--eval-seconds", "5", "--learning-starts", "100"]
    argv += ["--out", str(tmp_path), "--no-progress"]
    main(argv)
    run = tmp_path / f"track-combined-residual-tuned-{algo}-s0"
    agent = load_agent(run / "model.zip")
    assert isinstance(agent, ResidualAgent) and agent.metadata["algo"] == algo
    rows = (run / "evaluations.csv").read_text().splitlines()
    assert len(rows) == 3  # header, step 0, final


def _native_track_vector(num_envs: int = 4, scenario: str = "combined"):
    import gymnasium as gym

    from pbc_envs.scenarios import TASK_IDS, scenario_kwargs

    return gym.make_vec(
        TASK_IDS["track"],
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        **scenario_kwargs("track", scenario),
    )


def test_untrained_vector_residual_reproduces_the_pbc_bit_for_bit():
    """ResidualVecEnv under VecNormalize (learner input normalized, PBC on raw obs), combined scenario, more than
    one episode (autoresets included): executed actions, observations, rewards and dones equal the PBC's."""
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.residual.envs import ResidualVecEnv
    from pbc_envs.sb3 import SB3VecEnvAdapter

    pbc_vec = SB3VecEnvAdapter(_native_track_vector())
    residual_vec = ResidualVecEnv(SB3VecEnvAdapter(_native_track_vector()), scale=0.05, features="tracking_error")
    outer = VecNormalize(residual_vec, norm_reward=False)
    model = zero_init_residual(PPO("MlpPolicy", outer, policy_kwargs=small(), seed=0, device="cpu"), -2.0)
    pbc = PBCTracker.for_env(pbc_vec.env)
    pbc_vec.seed(3)
    outer.seed(3)
    obs_pbc, obs = pbc_vec.reset(), outer.reset()
    assert obs.shape == (4, 26)
    done_count = 0
    for _ in range(1250):
        action_pbc, _ = pbc.predict(obs_pbc, deterministic=True)
        residual, _ = model.predict(obs, deterministic=True)
        assert np.all(residual == 0.0)
        obs, rewards, dones, infos = outer.step(residual)
        np.testing.assert_array_equal(np.stack([info["executed_action"] for info in infos]), action_pbc)
        obs_pbc, rewards_pbc, dones_pbc, _ = pbc_vec.step(action_pbc)
        np.testing.assert_array_equal(outer.get_original_obs()[:, :20], obs_pbc)
        np.testing.assert_array_equal(outer.get_original_reward(), rewards_pbc)
        np.testing.assert_array_equal(dones, dones_pbc)
        done_count += int(dones.sum())
    assert done_count == 4  # every env finished its 1200-step episode once


def test_vector_agent_with_features_and_normalizer_save_load(tmp_path):
    """Residual and pure (ZeroPolicy) agents with features and frozen normalization: identical after save → load,
    and the agent's predict equals the PBC + residual computed from the vector wrapper's own learner input."""
    from agents.residual.envs import ResidualVecEnv, ZeroPolicy
    from agents.residual.features import ObservationNormalizer, learner_observation
    from pbc_envs.sb3 import SB3VecEnvAdapter

    env = make_env("track", "noisy")
    observations = np.stack([env.reset(seed=s)[0] for s in range(8)])
    for base, scale, include in ((None, 0.05, True), (ZeroPolicy(), 1.0, False)):
        vec = ResidualVecEnv(SB3VecEnvAdapter(_native_track_vector(2)), base, scale, include, "tracking_error")
        model = PPO("MlpPolicy", vec, policy_kwargs=small(), seed=1, device="cpu")  # random, nonzero weights
        dim = vec.observation_space.shape[0]
        normalizer = ObservationNormalizer(np.linspace(-1, 1, dim), np.linspace(0.5, 2, dim))
        agent = ResidualAgent.from_wrapper(model, vec, metadata={"algo": "ppo", "task": "track"}, normalizer=normalizer)
        loaded = load_agent(agent.save(tmp_path / f"agent-{scale}"))
        assert isinstance(loaded, ResidualAgent) and loaded.features == "tracking_error"
        assert isinstance(loaded.base_policy, type(vec.base_policy))
        actions = agent.predict(observations, deterministic=True)[0]
        np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], actions)
        base_actions = vec.base_policy.predict(observations)[0]
        learner_input = learner_observation(observations, base_actions, include, "tracking_error", normalizer)
        residual = model.predict(learner_input, deterministic=True)[0]
        np.testing.assert_array_equal(actions, np.clip(base_actions + np.float32(scale) * residual, -1, 1))


def test_tracking_error_features_in_the_reference_frame():
    from agents.residual.features import tracking_error_features
    from pbc_envs.tasks import track_observation

    theta_d, theta = 0.5, 0.5 + 0.3
    state = [1.0 + np.cos(theta_d) * 0.2, 2.0 + np.sin(theta_d) * 0.2, theta, 0.0, 0.0]
    obs = track_observation(np.array([state]), [1.0, 2.0, theta_d], [0.0, 0.0], [0.0, 0.0])[0]
    np.testing.assert_allclose(tracking_error_features(obs), [0.2, 0.0, np.sin(0.3), np.cos(0.3) - 1], atol=1e-6)
    with pytest.raises(ValueError, match="20 columns"):
        tracking_error_features(np.zeros(8))


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["residual", "pure"])
def test_pbc_train_vector_smoke(mode, tmp_path):
    from agents.training.pbc_train import main

    argv = ["--algo", "ppo", "--mode", mode, "--scenario", "combined", "--timesteps", "512", "--vector-env"]
    argv += ["--n-envs", "4", "--n-steps", "64", "--batch-size", "64", "--n-epochs", "1", "--eval-every", "256"]
    argv += ["--history", "1", "--normalize-observation", "--normalize-reward", "--keep-best"]
    argv += ["--eval-episodes", "1", "--eval-seconds", "5", "--out", str(tmp_path), "--no-progress"]
    if mode == "pure":
        argv += ["--select-on", "rmse"]
    main(argv)
    run = tmp_path / ("track-combined-residual-tuned-ppo-s0" if mode == "residual" else "track-combined-pure-ppo-s0")
    agent = load_agent(run / "model.zip")
    assert isinstance(agent, ResidualAgent) and agent.normalizer is not None
    assert agent.metadata["mode"] == mode and (run / "final.zip").exists() and agent.history == 1
    assert len((run / "evaluations.csv").read_text().splitlines()) == 4  # header, steps 0, 256, 512


def test_history_agent_matches_the_vec_env_across_episodes_and_survives_save_load(tmp_path):
    from agents.registry import load_agent
    from agents.residual.agent import ResidualAgent
    from agents.residual.envs import ResidualVecEnv
    from pbc_envs.sb3 import SB3VecEnvAdapter

    native = gym.make_vec(
        "pbc_envs/DiffDriveTrack-v2",
        num_envs=3,
        vectorization_mode="vector_entry_point",
        control_delay=(0, 2),
        max_episode_steps=30,
    )
    venv = ResidualVecEnv(SB3VecEnvAdapter(native), PBCTracker.for_env(native, "tuned"), 0.3, True, history=2)
    assert venv.observation_space.shape == (20 + 2 + 8 + 3,)
    model = PPO("MlpPolicy", venv, policy_kwargs=small(), seed=0, device="cpu")  # random weights: a real residual
    agent = ResidualAgent.from_wrapper(model, venv, metadata={"algo": "ppo"})
    loaded = load_agent(agent.save(tmp_path / "agent"))
    assert loaded.history == 2
    venv.seed(1)
    obs = venv.reset()
    state, loaded_state, start = None, None, np.ones(3, bool)
    for _ in range(70):  # two episode boundaries
        raw = venv._observations
        action, state = agent.predict(raw, state, start, deterministic=True)
        again, loaded_state = loaded.predict(raw, loaded_state, start, deterministic=True)
        np.testing.assert_array_equal(action, again)
        obs, _, dones, infos = venv.step(model.predict(obs, deterministic=True)[0])
        np.testing.assert_array_equal(np.stack([info["executed_action"] for info in infos]), action)
        start = dones
    # the history columns hold the last executed actions (newest first) and the velocities they were chosen at
    np.testing.assert_array_equal(obs[:, 22:24], np.stack([info["executed_action"] for info in infos]))
