algo: sac
env_id: slungenv/Waypoints-v0
out: baselines/checkpoints/rsac_waypoints_mismatch_ekf_ft/seed27
timesteps: 100000
seed: 27
residual: true
env_kwargs:
  obs_mode: ekf
  control_freq: 100.0
  reward_weights:
    tracking_scale: 0.05
    waypoint: 0.0
  residual_scale:
  - 0.1
  - 0.02
  - 0.02
  - 0.02
  randomization:
    payload_mass:
    - 0.5
    - 1.5
    cable_length:
    - 0.8
    - 1.2
  action_mode: residual
eval_env_kwargs: {}
algo_kwargs:
  learning_rate: 0.0001
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  gamma: 0.98
  ent_coef: auto_0.001
  policy_kwargs:
    net_arch:
    - 128
    - 128
  target_entropy: -6.0
policy: MlpPolicy
n_envs: 1
vec_env: native
normalize:
  norm_obs: true
  norm_reward: false
eval_freq: 25000
eval_episodes: 10
checkpoint_freq: 25000
residual_log_std: -3.0
actor_warmup: 5000
hover_init: false
frame_stack: 1
noise_type: null
noise_std: null
init_from: baselines/checkpoints/rsac_waypoints_mismatch/seed27/model.zip
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-17T23:47:58+00:00'
  command: python -m train --algo sac --env slungenv/Waypoints-v0 --residual --seed
    27 --timesteps 100000 --env-kwargs obs_mode=ekf --hyperparams learning_rate=1e-4
    --init-from baselines/checkpoints/rsac_waypoints_mismatch/seed27/model.zip --out
    runs/rsac_ekf_ft_s27 --threads 1 --no-progress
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
    commit: 711d7a599646600387c7d02373cd9ec3154aae57
    dirty: false
  lock_matches: true
  cpu_count: 2
  seeds:
    train:
    - - 27
      - 28
    selection:
    - - 100027
      - 100028
    - - 300200
      - 300250
published:
  from_run: runs/rsac_ekf_ft_s27
  model: model.zip
  step: 100000
  best_eval:
    step: 100000
    mean_return: 3.7989706993103027
