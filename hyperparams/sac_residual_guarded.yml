# RL Baselines3 Zoo hyperparameters: residual SAC on the tuned PBC trained behind the passivity guard
# (a = clip(a_PBC + Δa', −1, 1), Δa' the guarded s·a_RL: agents.residual.guard.guard_residual).
#   python -m rl_zoo3.train --algo sac --env pbc_envs/DiffDriveTrack-v2 --gym-packages pbc_envs \
#       --conf-file hyperparams/sac_residual_guarded.yml --seed 0 -f logs/residual-guarded
# agents/protocol/compare.py's "residual-tuned-sac-guarded" agent: sac_residual.yml with passivity_guard: true in the
# residual wrapper (pbc-train --passivity-guard). Not expressible here, as in sac_residual.yml: the tracking agent
# trains a quarter of its robots on the nominal plant (pbc-train --nominal-share 0.25, agents.training.mixture) and selects
# on 128 starts (pbc-train's selection, not the Zoo's).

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
        passivity_guard: true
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
        passivity_guard: true
    - agents.zoo.ScaleReward:
        scale: 0.1
  callback:
    - agents.zoo.ZeroInitResidual:
        initial_log_std: -1.0
  env_kwargs: *randomized
