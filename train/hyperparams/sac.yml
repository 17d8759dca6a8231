# SAC hyperparameters keyed by env id (rl-baselines3-zoo style; see train/config.py).
# Trainer keys: n_timesteps n_envs normalize policy env_kwargs eval_freq eval_episodes
# checkpoint_freq residual_log_std; everything else goes to stable_baselines3.SAC.
# Budgets are sized for a 2-core machine (one env, one torch thread: ~60-80 steps/s).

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

# From scratch on ground-truth state, collective thrust + body rates at 50 Hz (a 2 s horizon
# at gamma 0.99). The per-step reward is ~0.01 (rate terms are scaled by dt), so the entropy
# coefficient starts at 0.01 instead of SB3's 1.0, which would swamp it for ~15k updates.
slungenv/Hover-v0:
  n_timesteps: 60000
  n_envs: 1
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  env_kwargs: {obs_mode: state, action_mode: ctbr, control_freq: 50.0}
  learning_rate: 3.0e-4
  buffer_size: 100000
  learning_starts: 2000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  ent_coef: auto_0.01
  eval_freq: 5000
  eval_episodes: 10
  checkpoint_freq: 10000
  policy_kwargs:
    net_arch: [128, 128]
