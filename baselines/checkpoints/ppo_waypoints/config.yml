algo: ppo
env_id: slungenv/Waypoints-v0
out: baselines/checkpoints/ppo_waypoints
timesteps: 100000
seed: 0
residual: false
env_kwargs:
  obs_mode: state
  action_mode: motors
  control_freq: 50.0
  reward_weights:
    tracking_scale: 0.5
algo_kwargs:
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch:
    - 64
    - 64
    activation_fn: tanh
    log_std_init: -1.0
policy: MlpPolicy
n_envs: 2
vec_env: subproc
normalize:
  norm_obs: true
  norm_reward: true
eval_freq: 20000
eval_episodes: 5
checkpoint_freq: 50000
residual_log_std: -3.0
actor_warmup: 0
noise_type: null
noise_std: null
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-13T02:07:58+00:00'
  command: python -m train --algo ppo --env slungenv/Waypoints-v0 --seed 0 --out runs/ppo_waypoints
    --no-progress
  git_commit: db3e7134df8e5ddce2d1771ddf5ddbecc621100b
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
      - 2
    selection:
    - - 1000
      - 1050
    - - 100000
      - 100001
published:
  from_run: runs/ppo_waypoints
  model: best_model.zip
  step: 60000
  best_eval:
    step: 60000
    mean_return: -10.2785164
