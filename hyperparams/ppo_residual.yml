# RL Baselines3 Zoo hyperparameters: residual PPO on the tuned PBC (a = clip(a_PBC + s·a_RL, −1, 1)).
#   python -m rl_zoo3.train --algo ppo --env pbc_envs/DiffDriveTrack-v2 --gym-packages pbc_envs \
#       --conf-file hyperparams/ppo_residual.yml --seed 0 -f logs/residual
# agents/protocol/compare.py's "residual-tuned" agent: PPO_SETTINGS as in ppo.yml, the tuned base, residual scale 0.3
# (track) / 0.05 (stabilize), initial log-std −0.5 / −1, the learner's last actor layer zeroed before the first
# update (agents.zoo.ZeroInitResidual: the untrained agent is the PBC), trained on the `randomized` scenario with
# the v2 reward minus its alive unit (reward_offset: -1). The Zoo keeps the best model by return; pbc-train's
# no-harm selection (randomized + nominal starts against the PBC) has no Zoo counterpart.
# For the paper's gains set `base: paper`; the passivity guard is `passivity_guard: true`.

pbc_envs/DiffDriveTrack-v2:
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
    - agents.zoo.residual:
        base: tuned
        scale: 0.3
        history: 1
        reward_offset: -1.0
  callback:
    - agents.zoo.ZeroInitResidual:
        initial_log_std: -0.5
  env_kwargs: &randomized # pbc_envs.scenarios.scenario_kwargs(task, "randomized")
    damping: [10.0, 5.0]
    control_delay: [0, 2]
    randomization: {m: [0.7, 1.8], I: [0.7, 1.8], J: [0.7, 1.8], damping: [0.01, 1.5]}

pbc_envs/DiffDriveStabilize-v2:
  n_timesteps: !!float 6e5
  policy: MlpPolicy
  n_envs: 64
  n_steps: 64
  batch_size: 512
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  clip_range: 0.2
  normalize: true
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=[64, 64])"
  env_wrapper:
    - agents.zoo.residual:
        base: tuned
        scale: 0.05
        history: 1
        reward_offset: -1.0
  callback:
    - agents.zoo.ZeroInitResidual:
        initial_log_std: -1.0
  env_kwargs: *randomized
