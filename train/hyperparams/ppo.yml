# PPO hyperparameters keyed by env id (rl-baselines3-zoo style; see train/config.py).
# Trainer keys (train.config.TRAINER_KEYS: budget, envs, normalisation, evaluation, init,
# curriculum evaluation env, ...); everything else goes to stable_baselines3.PPO.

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
# (hover_init) with a small action std (e^-2 = 0.14 of the +-1 range; with e^-1 and the 20 m
# proximity slope the deterministic policy hit the floor within 1 s while the noisy one
# survived). Curriculum: the release
# angle is drawn in [0, 60] deg at every reset (release_angle_deg), so the first episodes are
# easy holds; the periodic evaluation, which picks best_model, flies the task's 60 deg.
# Reward: the 0.2 m tracking term (weight 2: the 5 cm hold needs its slope near the target)
# plus the linear proximity term capped at 2 m (slope 0.5 per m and s out to 2 m). With the
# cap at the arena wall (20 m) the proximity term was a survival bonus: PPO learned to
# survive and sank 1.3 m in 5 s, since 1 m of error cost only 0.05 per second. gamma 0.995:
# a 4 s horizon at 50 Hz, the time the swing takes to settle.
slungenv/Hover-v0:
  n_timesteps: 5000000
  n_envs: 4
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  hover_init: true
  env_kwargs:
    obs_mode: state
    action_mode: ctbr
    control_freq: 50.0
    release_angle_deg: [0, 60]
    reward_weights: {tracking: 2.0, proximity: 1.0, proximity_cap: 2.0}
  eval_env_kwargs: {release_angle_deg: 60}
  n_steps: 2048
  batch_size: 512
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  eval_freq: 100000
  eval_episodes: 20
  checkpoint_freq: 100000
  policy_kwargs:
    net_arch: [128, 128]
    activation_fn: tanh
    log_std_init: -2.0

# From scratch, with Hover-v0's recipe (ctbr at 50 Hz from the hover command, small action
# std, the 0.2 m tracking term at weight 2 plus the proximity slope out to 2 m, gamma 0.995)
# and a curriculum over the plan's speed: every reset draws aggressiveness in [0.75, 1]
# (the course flown in T_min / a); the periodic evaluation (selection seeds) flies the task's
# plans at the limits (1). Published at the final step: the hover start scores the best
# evaluation return early on (it survives the 10 s), so best_model is the untrained policy. The first recipe (rotor thrusts, 64 x 64, the tracking term
# alone at a 0.5 m scale) drifted away from the course: 2.3 M steps, 0 % success, 4.6 m RMSE
# on the selection seeds, the tracking reward vanishing beyond about 1 m.
# 6M steps (the published runs: 3M, then resumed to 6M at stop 19, because their evaluation
# return on the selection seeds was still rising at 3M: 7.0, 8.7, 10.5, 11.1 over the last
# 0.8M steps of seed 11; the test range was not flown for that choice).
slungenv/Waypoints-v0:
  n_timesteps: 6000000
  n_envs: 4
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: true}
  hover_init: true
  env_kwargs:
    obs_mode: state
    action_mode: ctbr
    control_freq: 50.0
    aggressiveness: [0.75, 1.0]
    reward_weights: {tracking: 2.0, proximity: 1.0, proximity_cap: 2.0}
  eval_env_kwargs: {aggressiveness: 1.0}
  n_steps: 2048
  batch_size: 512
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  eval_freq: 200000
  eval_episodes: 10
  checkpoint_freq: 200000
  policy_kwargs:
    net_arch: [128, 128]
    activation_fn: tanh
    log_std_init: -2.0
