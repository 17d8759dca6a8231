# SAC hyperparameters keyed by env id (rl-baselines3-zoo style; see train/config.py).
# Trainer keys (train.config.TRAINER_KEYS: budget, envs, normalisation, evaluation, init,
# curriculum evaluation env, ...); everything else goes to stable_baselines3.SAC.
# Budgets are sized for a 2-core machine: one env, one torch thread, one gradient step per env
# step runs at ~60-80 steps/s, so 50k steps take ~12 min.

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
# at gamma 0.99). The policy starts at the hover command (hover_init: mean layer zeroed, its
# bias at hover thrust and zero rates), so the first episodes explore around hover instead of
# climbing away at the mid-range collective. The per-step reward is ~0.01 (rate terms are
# scaled by dt), so the entropy coefficient starts at 0.01 instead of SB3's 1.0, which would
# swamp it. Reward: the default 0.2 m tracking term plus the linear proximity term (its slope
# reaches metres out, where the tracking term is flat; positive, so surviving beats crashing).
# The published checkpoint: seed 1, 150k steps then --resume to 250k. With tracking weight 1
# and gamma 0.99 (seed 0, 150k steps) the result was no better (0 % success, more crashes).
slungenv/Hover-v0:
  n_timesteps: 250000
  n_envs: 1
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  hover_init: true
  env_kwargs:
    obs_mode: state
    action_mode: ctbr
    control_freq: 50.0
    reward_weights: {proximity: 1.0, tracking: 2.0}
  learning_rate: 3.0e-4
  buffer_size: 300000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.98
  tau: 0.005
  ent_coef: auto_0.01
  eval_freq: 10000
  eval_episodes: 10
  checkpoint_freq: 25000
  policy_kwargs:
    net_arch: [128, 128]

# From scratch: as Hover-v0 (10 s episodes, a new random course per reset).
# Residual (--residual): a correction to the expert at the expert's 100 Hz, trained under the
# mismatch the evaluation uses (payload mass +-50 %, cable length +-20 %; the expert keeps the
# nominal model). The mean layer starts at zero and the std at e^-3 (residual_log_std), so the
# policy starts as the expert, and only the critic learns for the first 5000 steps
# (actor_warmup): updating the actor against an untrained critic drove it from the expert's
# return ~10 to ~3 within 4000 steps. The published run (seed 7, best evaluation at 150k):
# * residual range 0.1 of the wrench range on the collective thrust (+-0.9 N, about the weight
#   error of a +-60 % payload) and 0.02 on the moments: with 0.1 on the moments the policy
#   chattered them at the limits and, on 2 of 50 episodes, threw the payload into the frame
#   (the expert's 31 rad/s attitude loop fights a residual moment; what it can shift is the
#   thrust);
# * tracking scale 0.05 m and no waypoint bonus: at 0.2 m the expert's 6-9 cm errors sit on the
#   flat top of the term (a hand-made correction that cut the RMSE by 20 % on 10 episodes
#   raised the return by 3 % at 0.2 m, by 49 % at 0.05 m), and the bonus only adds noise;
# * the current observation only (frame_stack 1), gamma 0.98: the correction that pays is a
#   fast feedback one; with a 4-frame history the same reward did not improve in 50k steps.
# The entropy target -6 (std ~0.05) keeps exploration small, the entropy coefficient starts at
# 1e-3 (the reward is ~0.01 per step); one random warm-up episode (learning_starts) shows the
# critic what large corrections do.
slungenv/Waypoints-v0:
  n_timesteps: 20000
  n_envs: 1
  policy: MlpPolicy
  normalize: {norm_obs: true, norm_reward: false}
  env_kwargs:
    obs_mode: state
    action_mode: ctbr
    control_freq: 50.0
    reward_weights: {tracking_scale: 0.5}
  learning_rate: 3.0e-4
  buffer_size: 100000
  learning_starts: 2000
  batch_size: 256
  gamma: 0.99
  ent_coef: auto_0.01
  eval_freq: 5000
  eval_episodes: 5
  checkpoint_freq: 10000
  policy_kwargs:
    net_arch: [128, 128]
  residual:
    n_timesteps: 150000
    frame_stack: 1
    env_kwargs:
      action_mode: residual
      residual_scale: [0.1, 0.02, 0.02, 0.02]
      control_freq: 100.0
      reward_weights: {tracking_scale: 0.05, waypoint: 0.0}
      randomization: {payload_mass: [0.5, 1.5], cable_length: [0.8, 1.2]}
    learning_starts: 1000
    gamma: 0.98
    ent_coef: auto_0.001
    target_entropy: -6.0
    residual_log_std: -3.0
    actor_warmup: 5000
    eval_freq: 25000
    eval_episodes: 10
    checkpoint_freq: 25000
