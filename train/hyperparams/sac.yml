# SAC hyperparameters keyed by env id (rl-baselines3-zoo style; see train/config.py).
# Trainer keys: n_timesteps n_envs normalize policy env_kwargs eval_freq eval_episodes
# checkpoint_freq residual_log_std; everything else goes to stable_baselines3.SAC.

default:
  n_timesteps: 50000
  n_envs: 1
  policy: MlpPolicy
  normalize: false
  learning_rate: 3.0e-4
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.99
  policy_kwargs:
    net_arch: [128, 128]
