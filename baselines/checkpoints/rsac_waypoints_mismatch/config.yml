algo: sac
env_id: slungenv/Waypoints-v0
out: baselines/checkpoints/rsac_waypoints_mismatch
timesteps: 400000
seed: 7
residual: true
env_kwargs:
  obs_mode: state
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
  learning_rate: 0.0003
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
vec_env: subproc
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
init_from: null
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-13T08:58:33+00:00'
  command: 'python -m train --algo sac --env slungenv/Waypoints-v0 --residual --env-kwargs
    reward_weights={tracking_scale: 0.05, waypoint: 0.0} residual_scale=[0.1, 0.02,
    0.02, 0.02] --hyperparams frame_stack=1 gamma=0.98 --timesteps 400000 --seed 7
    --out runs/s4/rsac_d --no-progress'
  git_commit: caf0112755070d823a0280ebec73aad1fab6cb56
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
    - - 7
      - 8
    selection:
    - - 1000
      - 1050
    - - 7100
      - 7120
    - - 20000
      - 20050
    - - 100007
      - 100008
    - - 300200
      - 300250
published:
  from_run: runs/s4/rsac_d
  model: best_model.zip
  step: 150000
  best_eval:
    step: 150000
    mean_return: 5.6015946
