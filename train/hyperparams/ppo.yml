# PPO hyperparameters keyed by env id (rl-baselines3-zoo style; see train/config.py).
# Trainer keys: n_timesteps n_envs normalize policy env_kwargs eval_freq eval_episodes
# checkpoint_freq residual_log_std; everything else goes to stable_baselines3.PPO.

default:
  n_timesteps: 100000
  n_envs: 2
  policy: MlpPolicy
  normalize: true
  n_steps: 1024
  batch_size: 64
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch: [64, 64]
