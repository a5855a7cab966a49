# RL Baselines3 Zoo hyperparameters: pure PPO (the learner gives the whole action). docs/zoo.md has the commands:
#   python -m rl_zoo3.train --algo ppo --env pbc_envs/DiffDriveTrack-v2 --gym-packages pbc_envs \
#       --conf-file hyperparams/ppo.yml --seed 0 -f logs/pure
# The settings of the project's comparison (agents/protocol/compare.py: PPO_SETTINGS, AGENTS["pure"], TIMESTEPS): 64 envs,
# the Optuna search's best trial per task (experiments/tune_pure_rl.py, models/tuning/<task>/pure-ppo/best.json), for
# tracking with the two settings added after it (agents/protocol/compare.py: PURE_PRECISION): a linearly decaying step size
# (the Zoo's lin_<value>) and the sharper training reward cost_bound = 1, for both PPO's KL bound target_kl = 0.02
# (agents/protocol/compare.py: PURE_STABLE); normalized input and reward, trained on the
# `randomized` scenario (pbc_envs.scenarios). The 64 envs are single
# envs in the Zoo's DummyVecEnv, not pbc-train's native vector env: same samples, slower.
# tests/test_zoo.py checks these values against agents/protocol/compare.py and pbc_envs/scenarios.py.

pbc_envs/DiffDriveTrack-v2:
  n_timesteps: !!float 3e6
  policy: MlpPolicy
  n_envs: 64
  n_steps: 64
  batch_size: 2048
  n_epochs: 20
  learning_rate: lin_0.000984246411440149
  gamma: 0.99
  clip_range: 0.3
  target_kl: 0.02
  normalize: true
  policy_kwargs: "dict(log_std_init=-0.06318108147944895, net_arch=[128, 128])"
  env_wrapper:
    - agents.zoo.pure:
        history: 0
  env_kwargs: # pbc_envs.scenarios.scenario_kwargs(task, "randomized"), plus the training reward's cost_bound
    damping: [10.0, 5.0]
    control_delay: [0, 2]
    randomization: &randomization {m: [0.7, 1.8], I: [0.7, 1.8], J: [0.7, 1.8], damping: [0.01, 1.5]}
    cost_bound: 1.0

pbc_envs/DiffDriveStabilize-v2:
  n_timesteps: !!float 2e6
  policy: MlpPolicy
  n_envs: 64
  n_steps: 128
  batch_size: 1024
  n_epochs: 5
  learning_rate: !!float 0.0009478968677765566
  gamma: 0.99
  clip_range: 0.3
  target_kl: 0.02
  normalize: true
  policy_kwargs: "dict(log_std_init=-0.10605570363567884, net_arch=[128, 128])"
  env_wrapper:
    - agents.zoo.pure:
        history: 1
  env_kwargs: # pbc_envs.scenarios.scenario_kwargs(task, "randomized")
    damping: [10.0, 5.0]
    control_delay: [0, 2]
    randomization: *randomization
