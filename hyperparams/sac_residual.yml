# RL Baselines3 Zoo hyperparameters: residual SAC on the tuned PBC (a = clip(a_PBC + s·a_RL, −1, 1)).
#   python -m rl_zoo3.train --algo sac --env pbc_envs/DiffDriveTrack-v2 --gym-packages pbc_envs \
#       --conf-file hyperparams/sac_residual.yml --seed 0 -f logs/residual
# agents/protocol/compare.py's "residual-tuned-sac" agent: SAC_SETTINGS and pbc-train's SAC defaults (16 envs, lr 3e-4, gamma
# 0.99, nets 64x64, entropy coefficient auto from 0.01, normalized input, the learner memory history 1, the
# training reward scale 0.1: agents.zoo.ScaleReward), the tuned base, residual scale 0.3
# (track) / 0.05 (stabilize), the last actor layer zeroed and its log-std bias set to −1 before the first update
# (agents.zoo.ZeroInitResidual), trained on the `randomized` scenario with the v2 reward minus its alive unit.
# Not expressible here: the tracking agent trains a quarter of its robots on the nominal plant
# (pbc-train --nominal-share 0.25, agents.training.mixture; the Zoo builds every env from one env_kwargs) and selects on
# 128 starts (pbc-train's selection, not the Zoo's).

pbc_envs/DiffDriveTrack-v2:
  n_timesteps: !!float 1.2e6
  policy: MlpPolicy
  n_envs: 16
  learning_rate: !!float 3e-4
  gamma: 0.99
  batch_size: 256
  buffer_size: 1200000
  learning_starts: 1000
  ent_coef: auto_0.01
  normalize: "dict(norm_obs=True, norm_reward=False)"
  policy_kwargs: "dict(net_arch=[64, 64])"
  env_wrapper:
    - agents.zoo.residual:
        base: tuned
        scale: 0.3
        history: 1
        reward_offset: -1.0
    - agents.zoo.ScaleReward:
        scale: 0.1
  callback:
    - agents.zoo.ZeroInitResidual:
        initial_log_std: -1.0
  env_kwargs: &randomized # pbc_envs.scenarios.scenario_kwargs(task, "randomized")
    damping: [10.0, 5.0]
    control_delay: [0, 2]
    randomization: {m: [0.7, 1.8], I: [0.7, 1.8], J: [0.7, 1.8], damping: [0.01, 1.5]}

pbc_envs/DiffDriveStabilize-v2:
  n_timesteps: !!float 4e5
  policy: MlpPolicy
  n_envs: 16
  learning_rate: !!float 3e-4
  gamma: 0.99
  batch_size: 256
  buffer_size: 400000
  learning_starts: 1000
  ent_coef: auto_0.01
  normalize: "dict(norm_obs=True, norm_reward=False)"
  policy_kwargs: "dict(net_arch=[64, 64])"
  env_wrapper:
    - agents.zoo.residual:
        base: tuned
        scale: 0.05
        history: 1
        reward_offset: -1.0
    - agents.zoo.ScaleReward:
        scale: 0.1
  callback:
    - agents.zoo.ZeroInitResidual:
        initial_log_std: -1.0
  env_kwargs: *randomized
