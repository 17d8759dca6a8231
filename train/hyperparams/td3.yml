# TD3 hyperparameters keyed by env id (rl-baselines3-zoo style; see train/config.py).
# Trainer keys (train.config.TRAINER_KEYS: budget, envs, normalisation, evaluation, init,
# curriculum evaluation env, ...); everything else goes to stable_baselines3.TD3.

default:
  n_timesteps: 50000
  n_envs: 1
  policy: MlpPolicy
  normalize: false
  learning_rate: 1.0e-3
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.99
  noise_type: normal
  noise_std: 0.1
  policy_kwargs:
    net_arch: [128, 128]
