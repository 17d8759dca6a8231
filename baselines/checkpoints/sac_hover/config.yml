algo: sac
env_id: slungenv/Hover-v0
out: baselines/checkpoints/sac_hover
timesteps: 250000
seed: 1
residual: false
env_kwargs:
  obs_mode: state
  action_mode: ctbr
  control_freq: 50.0
  reward_weights:
    proximity: 1.0
    tracking: 2.0
algo_kwargs:
  learning_rate: 0.0003
  buffer_size: 300000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.98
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
eval_freq: 10000
eval_episodes: 10
checkpoint_freq: 25000
residual_log_std: -3.0
actor_warmup: 0
hover_init: true
frame_stack: 1
noise_type: null
noise_std: null
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-13T04:17:09+00:00'
  command: python -m train --resume --out runs/s2/sac_hover_d --timesteps 250000 --no-progress
  git_commit: 060e0465ca24171d203b3fb7f672c2f549fe3eed
  versions:
    python: 3.11.7
    numpy: 2.4.6
    gymnasium: 1.4.0
    stable_baselines3: 2.9.2
    torch: 2.13.0+cpu
    mujoco: 4.0.1
    slungenv: 0.1.0
  cpu_count: 2
  resumed_from_step: 150000
  seeds:
    train:
    - - 1
      - 2
    - - 150001
      - 150002
    selection:
    - - 1000
      - 1050
    - - 100001
      - 100002
published:
  from_run: runs/s2/sac_hover_d
  model: model.zip
  step: 250000
  best_eval:
    step: 0
    mean_return: 5.299081
