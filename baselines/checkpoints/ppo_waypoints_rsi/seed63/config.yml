algo: ppo
env_id: slungenv/Waypoints-v0
out: baselines/checkpoints/ppo_waypoints_rsi/seed63
timesteps: 4000000
seed: 63
residual: false
env_kwargs:
  obs_mode: state
  action_mode: ctbr
  control_freq: 50.0
  aggressiveness:
  - 0.75
  - 1.0
  reward_weights:
    tracking: 2.0
    proximity: 1.0
    proximity_cap: 2.0
  start_phase:
  - 0.0
  - 0.9
eval_env_kwargs:
  aggressiveness: 1.0
  start_phase: 0.0
algo_kwargs:
  n_steps: 2048
  batch_size: 512
  n_epochs: 10
  learning_rate: 0.0003
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch:
    - 128
    - 128
    activation_fn: tanh
    log_std_init: -2.0
policy: MlpPolicy
n_envs: 4
vec_env: native
normalize:
  norm_obs: true
  norm_reward: true
eval_freq: 200000
eval_episodes: 10
checkpoint_freq: 200000
residual_log_std: -3.0
actor_warmup: 0
hover_init: true
frame_stack: 1
noise_type: null
noise_std: null
init_from: null
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-18T15:17:48+00:00'
  command: 'python -m train --algo ppo --env slungenv/Waypoints-v0 --env-kwargs start_phase=[0.0,0.9]
    --hyperparams eval_env_kwargs={aggressiveness: 1.0, start_phase: 0.0} --seed 63
    --timesteps 4000000 --threads 1 --no-progress --out runs/ppo_wp_rsi_s63'
  versions:
    python: 3.11.7
    numpy: 2.4.6
    mujoco: 4.1.0
    torch: 2.13.0+cpu
    stable_baselines3: 2.9.2
    gymnasium: 1.4.0
    osqp: 1.1.3
    scipy: 1.17.1
    numba: 0.68.1
    llvmlite: 0.50.0
    slungenv: 0.1.0
  cpu: AMD EPYC
  cpu_features:
  - sse4_2
  - avx
  - avx2
  - fma
  platform: Linux-6.18.44-fc-v2836-x86_64-with-glibc2.36
  git:
    commit: 48101186d2e642516996c5db0400746aa7eeb465
    dirty: false
  lock_matches: true
  cpu_count: 2
  seeds:
    train:
    - - 63
      - 67
    selection:
    - - 100063
      - 100064
published:
  from_run: runs/ppo_wp_rsi_s63
  model: best_model.zip
  step: 4000000
  best_eval:
    step: 4000000
    mean_return: 13.738752365112305
