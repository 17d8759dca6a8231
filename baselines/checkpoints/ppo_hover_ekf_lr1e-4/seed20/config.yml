algo: ppo
env_id: slungenv/Hover-v0
out: baselines/checkpoints/ppo_hover_ekf_lr1e-4/seed20
timesteps: 300000
seed: 20
residual: false
env_kwargs:
  obs_mode: ekf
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
  learning_rate: 0.0001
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
init_from: baselines/checkpoints/ppo_hover/model.zip
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-17T13:34:55+00:00'
  command: 'python -m train --algo ppo --env slungenv/Hover-v0 --vec-env dummy --timesteps
    300000 --seed 20 --env-kwargs obs_mode=ekf reward_weights={tracking: 2.0, tracking_scale:
    0.1, proximity: 1.0, proximity_cap: 2.0} --hyperparams learning_rate=1e-4 --init-from
    baselines/checkpoints/ppo_hover/model.zip --out runs/ppo_hover_ekf_lr1e-4_s20
    --no-progress'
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
  cpu: Intel(R) Xeon(R) Processor
  cpu_features:
  - sse4_2
  - avx
  - avx2
  - fma
  - avx512f
  - avx512_vnni
  - amx_tile
  platform: Linux-6.18.44-fc-v2771-x86_64-with-glibc2.36
  git:
    commit: 16383fe70d55ddd0c83b7fc5bf57dc53fb074fb6
    dirty: false
  lock_matches: true
  cpu_count: 2
  seeds:
    train:
    - - 1
      - 7
    - - 20
      - 24
    selection:
    - - 1000
      - 1050
    - - 100001
      - 100002
    - - 100003
      - 100004
    - - 100020
      - 100021
    - - 200000
      - 200020
    - - 200100
      - 200200
published:
  from_run: runs/ppo_hover_ekf_lr1e-4_s20
  model: model.zip
  step: 303104
  best_eval:
    step: 300000
    mean_return: 11.341921349999998
