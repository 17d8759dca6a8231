algo: sac
env_id: slungenv/Hover-v0
out: baselines/checkpoints/sac_hover
timesteps: 15000
seed: 0
residual: false
env_kwargs:
  obs_mode: state
  action_mode: ctbr
  control_freq: 50.0
  reward_weights:
    tracking_scale: 0.5
algo_kwargs:
  learning_rate: 0.0003
  buffer_size: 100000
  learning_starts: 2000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  ent_coef: auto_0.01
  policy_kwargs:
    net_arch:
    - 128
    - 128
policy: MlpPolicy
n_envs: 1
vec_env: subproc
normalize:
  norm_obs: true
  norm_reward: false
eval_freq: 5000
eval_episodes: 10
checkpoint_freq: 10000
residual_log_std: -3.0
actor_warmup: 0
noise_type: null
noise_std: null
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-13T02:12:43+00:00'
  command: python -m train --algo sac --env slungenv/Hover-v0 --seed 0 --timesteps
    15000 --out runs/sac_hover --no-progress
  git_commit: 4c6dada2f18f8341df85a2e09aa2d74b5046e576
  versions:
    python: 3.11.7
    numpy: 2.4.6
    gymnasium: 1.4.0
    stable_baselines3: 2.9.2
    torch: 2.13.0+cpu
    mujoco: 4.0.1
    slungenv: 0.1.0
  cpu_count: 2
published:
  from_run: runs/sac_hover
  model: model.zip
  step: 15000
  best_eval:
    step: 0
    mean_return: -10.730500099999999
