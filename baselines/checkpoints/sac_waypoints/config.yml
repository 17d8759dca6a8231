algo: sac
env_id: slungenv/Waypoints-v0
out: baselines/checkpoints/sac_waypoints
timesteps: 8000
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
eval_episodes: 5
checkpoint_freq: 10000
residual_log_std: -3.0
actor_warmup: 0
noise_type: null
noise_std: null
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-13T02:16:40+00:00'
  command: python -m train --algo sac --env slungenv/Waypoints-v0 --seed 0 --timesteps
    8000 --out runs/sac_waypoints --no-progress
  git_commit: 55a80b401214f435d52e0aad7f4e70ed6e3c7f2f
  versions:
    python: 3.11.7
    numpy: 2.4.6
    gymnasium: 1.4.0
    stable_baselines3: 2.9.2
    torch: 2.13.0+cpu
    mujoco: 4.0.1
    slungenv: 0.1.0
  cpu_count: 2
  seeds:
    train:
    - - 0
      - 1
    selection:
    - - 1000
      - 1050
    - - 100000
      - 100001
published:
  from_run: runs/sac_waypoints
  model: model.zip
  step: 8000
  best_eval:
    step: 0
    mean_return: -10.2158898
