algo: ppo
env_id: slungenv/Hover-v0
out: baselines/checkpoints/ppo_hover
timesteps: 2500000
seed: 3
residual: false
env_kwargs:
  obs_mode: state
  action_mode: ctbr
  control_freq: 50.0
  release_angle_deg:
  - 0
  - 60
  reward_weights:
    tracking: 2.0
    proximity: 1.0
    proximity_cap: 2.0
    tracking_scale: 0.1
eval_env_kwargs:
  release_angle_deg: 60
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
vec_env: dummy
normalize:
  norm_obs: true
  norm_reward: true
eval_freq: 100000
eval_episodes: 20
checkpoint_freq: 100000
residual_log_std: -3.0
actor_warmup: 0
hover_init: true
frame_stack: 1
noise_type: null
noise_std: null
init_from: baselines/checkpoints/ppo_hover/stage1/model.zip
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-13T06:31:35+00:00'
  command: 'python -m train --algo ppo --env slungenv/Hover-v0 --env-kwargs reward_weights={tracking:
    2.0, tracking_scale: 0.1, proximity: 1.0, proximity_cap: 2.0} --init-from runs/s3/ft_src/model.zip
    --n-envs 4 --vec-env dummy --timesteps 2500000 --seed 3 --out runs/s3/ppo_hover_ft
    --no-progress'
  git_commit: 826d10c79643546a10a77e403c8dab4e78ddcf8d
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
    - - 1
      - 7
    selection:
    - - 1000
      - 1050
    - - 100001
      - 100002
    - - 100003
      - 100004
    - - 200000
      - 200020
    - - 200100
      - 200200
published:
  from_run: runs/s3/ppo_hover_ft
  model: best_model.zip
  step: 1200000
  best_eval:
    step: 1200000
    mean_return: 12.075762350000002
  note: 'stage 2 of 2: fine-tuned from stage1/ (the run read init_from runs/s3/ft_src/model.zip,
    the same weights and observation statistics as stage1/model.zip) on the 0.1 m
    tracking scale; stage 1 (2.1M steps, 0.2 m tracking scale) is stage1/'
