# RL Baselines3 Zoo hyperparameters: pure PPO (the learner gives the whole action). docs/zoo.md has the commands:
#   python -m rl_zoo3.train --algo ppo --env pbc_envs/DiffDriveTrack-v2 --gym-packages pbc_envs \
#       --conf-file hyperparams/ppo.yml --seed 0 -f logs/pure
# The settings of the project's comparison (agents/compare.py: PPO_SETTINGS, AGENTS["pure"], TIMESTEPS): 64 envs,
# 64 steps each per rollout, minibatch 512, 10 epochs, lr 3e-4, gamma 0.99, normalized input and reward, the
# learner memory history 1, trained on the `randomized` scenario (pbc_envs.scenarios). The 64 envs are single envs
# in the Zoo's DummyVecEnv, not pbc-train's native vector env: same samples, slower.
# tests/test_zoo.py checks these values against agents/compare.py and pbc_envs/scenarios.py.

pbc_envs/DiffDriveTrack-v2: &pure-ppo
  n_timesteps: !!float 1.5e6
  policy: MlpPolicy
  n_envs: 64
  n_steps: 64
  batch_size: 512
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  clip_range: 0.2
  normalize: true
  policy_kwargs: "dict(log_std_init=-0.5, net_arch=[64, 64])"
  env_wrapper:
    - agents.zoo.pure:
        history: 1
  env_kwargs: &randomized # pbc_envs.scenarios.scenario_kwargs(task, "randomized")
    damping: [10.0, 5.0]
    control_delay: [0, 2]
    randomization: {m: [0.7, 1.8], I: [0.7, 1.8], J: [0.7, 1.8], damping: [0.01, 1.5]}

pbc_envs/DiffDriveStabilize-v2:
  <<: *pure-ppo
