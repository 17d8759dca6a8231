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

# From scratch on ground-truth state, normalised rotor thrusts at 50 Hz (the fastest env: the
# ctbr rate loop runs in Python at every physics step, ~7x slower; wrench lets the allocation's
# saturation policy lift the vehicle, which a policy learns to exploit). Observations and
# rewards normalised; a small initial action std (e^-1 = 0.37 of the +-1 range) because
# full-range random thrusts flip the vehicle within a few tenths of a second. The tracking
# reward is widened to 0.5 m: with the default 0.2 m it is ~0 beyond 0.5 m, so a policy that
# survives while drifting away gets no signal back to the target.
slungenv/Hover-v0:
  n_timesteps: 400000
  n_envs: 2
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  env_kwargs:
    obs_mode: state
    action_mode: motors
    control_freq: 50.0
    reward_weights: {tracking_scale: 0.5}
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  eval_freq: 20000
  eval_episodes: 10
  checkpoint_freq: 50000
  policy_kwargs:
    net_arch: [64, 64]
    activation_fn: tanh
    log_std_init: -1.0

# From scratch, as Hover-v0 (10 s episodes, a new random course per reset).
slungenv/Waypoints-v0:
  n_timesteps: 100000
  n_envs: 2
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  env_kwargs:
    obs_mode: state
    action_mode: motors
    control_freq: 50.0
    reward_weights: {tracking_scale: 0.5}
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  eval_freq: 20000
  eval_episodes: 5
  checkpoint_freq: 50000
  policy_kwargs:
    net_arch: [64, 64]
    activation_fn: tanh
    log_std_init: -1.0
