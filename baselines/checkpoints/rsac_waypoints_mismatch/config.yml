algo: sac
env_id: slungenv/Waypoints-v0
out: baselines/checkpoints/rsac_waypoints_mismatch
timesteps: 45000
seed: 0
residual: true
env_kwargs:
  obs_mode: state
  action_mode: residual
  control_freq: 100.0
  reward_weights:
    tracking_scale: 0.2
  residual_scale: 0.1
  randomization:
    payload_mass:
    - 0.5
    - 1.5
    cable_length:
    - 0.8
    - 1.2
algo_kwargs:
  learning_rate: 0.0003
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.99
  ent_coef: auto_0.001
  policy_kwargs:
    net_arch:
    - 128
    - 128
  target_entropy: -6.0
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
actor_warmup: 5000
noise_type: null
noise_std: null
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-13T01:57:14+00:00'
  command: python -m train --algo sac --env slungenv/Waypoints-v0 --residual --seed
    0 --out runs/rsac_waypoints_mismatch --no-progress
  git_commit: 7dafb724339690850a19ea01a0de935b0b1ffab7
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
  from_run: runs/rsac_waypoints_mismatch
  model: last.zip
  step: 35000
  best_eval:
    step: 5000
    mean_return: 9.734914
