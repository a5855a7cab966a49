# RL Baselines3 Zoo hyperparameters: pure SAC (the learner gives the whole action).
#   python -m rl_zoo3.train --algo sac --env pbc_envs/DiffDriveTrack-v2 --gym-packages pbc_envs \
#       --conf-file hyperparams/sac.yml --seed 0 -f logs/pure
# The SAC learner of agents/compare.py (SAC_SETTINGS, pbc-train's SAC defaults): 16 envs, lr 3e-4, gamma 0.99,
# normalized input (not reward), batch 256, 1000 random steps first, entropy coefficient auto from 0.01, the
# learner memory history 1 and pbc-train's training reward scale 0.1 (agents.zoo.ScaleReward; the Zoo's Monitor,
# its evaluations and its best model see the env's reward), trained on the `randomized` scenario.

pbc_envs/DiffDriveTrack-v2: &pure-sac
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  n_envs: 16
  learning_rate: !!float 3e-4
  gamma: 0.99
  batch_size: 256
  buffer_size: 200000
  learning_starts: 1000
  ent_coef: auto_0.01
  normalize: "dict(norm_obs=True, norm_reward=False)"
  policy_kwargs: "dict(net_arch=[64, 64])"
  env_wrapper:
    - agents.zoo.pure:
        history: 1
    - agents.zoo.ScaleReward:
        scale: 0.1
  env_kwargs: &randomized # pbc_envs.scenarios.scenario_kwargs(task, "randomized")
    damping: [10.0, 5.0]
    control_delay: [0, 2]
    randomization: {m: [0.7, 1.8], I: [0.7, 1.8], J: [0.7, 1.8], damping: [0.01, 1.5]}

pbc_envs/DiffDriveStabilize-v2:
  <<: *pure-sac
