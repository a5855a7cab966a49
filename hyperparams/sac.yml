# RL Baselines3 Zoo hyperparameters: pure SAC (the learner gives the whole action).
#   python -m rl_zoo3.train --algo sac --env pbc_envs/DiffDriveTrack-v2 --gym-packages pbc_envs \
#       --conf-file hyperparams/sac.yml --seed 0 -f logs/pure
# agents/protocol/compare.py's "pure-sac" agent (SAC_SETTINGS, pbc-train's SAC defaults and the Optuna search's best trial
# per task, experiments/tune_pure_rl.py --algo sac, models/tuning/<task>/pure-sac/best.json): 16 envs, normalized
# input (not reward), batch 256, a buffer of the whole run, 1000 random steps first, no learner memory (history 0,
# both searches' choice), pbc-train's training reward scale 0.1 (agents.zoo.ScaleReward; the Zoo's Monitor, its
# evaluations and its best model see the env's reward), trained on the `randomized` scenario.
# tests/test_zoo.py checks these values against agents/protocol/compare.py and pbc_envs/scenarios.py.

pbc_envs/DiffDriveTrack-v2:
  n_timesteps: !!float 4e5
  policy: MlpPolicy
  n_envs: 16
  learning_rate: !!float 0.00044148169636492354
  gamma: 0.995
  batch_size: 256
  buffer_size: 400000
  learning_starts: 1000
  ent_coef: auto_0.01
  normalize: "dict(norm_obs=True, norm_reward=False)"
  policy_kwargs: "dict(net_arch=[64, 64])"
  env_wrapper:
    - agents.zoo.pure:
        history: 0
    - agents.zoo.ScaleReward:
        scale: 0.1
  env_kwargs: &randomized # pbc_envs.scenarios.scenario_kwargs(task, "randomized")
    damping: [10.0, 5.0]
    control_delay: [0, 2]
    randomization: {m: [0.7, 1.8], I: [0.7, 1.8], J: [0.7, 1.8], damping: [0.01, 1.5]}

pbc_envs/DiffDriveStabilize-v2:
  n_timesteps: !!float 8e5
  policy: MlpPolicy
  n_envs: 16
  learning_rate: !!float 0.00018035092028643762
  gamma: 0.995
  batch_size: 256
  buffer_size: 800000
  learning_starts: 1000
  ent_coef: auto_0.001
  normalize: "dict(norm_obs=True, norm_reward=False)"
  policy_kwargs: "dict(net_arch=[256, 256])"
  env_wrapper:
    - agents.zoo.pure:
        history: 0
    - agents.zoo.ScaleReward:
        scale: 0.1
  env_kwargs: *randomized
