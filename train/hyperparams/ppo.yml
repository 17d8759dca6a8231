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

# From scratch on ground-truth state, collective thrust + body rates at 50 Hz (the rate loop
# does the fast attitude work; with raw rotor thrusts PPO spent 400k steps learning not to
# flip). Observations and rewards normalised; the policy starts at the hover command
# (hover_init) with a small action std (e^-1 = 0.37 of the +-1 range). Reward: the default
# 0.2 m tracking term (the 5 cm success needs its slope near the target) plus the linear
# proximity term, whose slope reaches metres out, where the tracking term is flat and a
# drifting policy would get no signal back (positive, so that surviving far off still beats
# crashing: a distance *penalty* taught PPO to crash early). The published ppo_hover checkpoint
# predates this entry (motors, tracking 1/e at 0.5 m: its config.yml); a 694k-step run of this
# entry survived stochastically but crashed deterministically (docs/results/README.md).
slungenv/Hover-v0:
  n_timesteps: 1500000
  n_envs: 2
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  hover_init: true
  env_kwargs:
    obs_mode: state
    action_mode: ctbr
    control_freq: 50.0
    reward_weights: {proximity: 1.0}
  n_steps: 2048
  batch_size: 512
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  eval_freq: 100000
  eval_episodes: 10
  checkpoint_freq: 100000
  policy_kwargs:
    net_arch: [128, 128]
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
