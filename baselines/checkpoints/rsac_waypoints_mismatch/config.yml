algo: sac
env_id: slungenv/Waypoints-v0
out: baselines/checkpoints/rsac_waypoints_mismatch
timesteps: 100000
seed: 0
residual: true
env_kwargs:
  obs_mode: state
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
  action_mode: residual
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
eval_freq: 25000
eval_episodes: 10
checkpoint_freq: 25000
residual_log_std: -3.0
actor_warmup: 5000
hover_init: false
frame_stack: 4
noise_type: null
noise_std: null
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-13T03:49:12+00:00'
  command: python -m train --algo sac --env slungenv/Waypoints-v0 --residual --timesteps
    100000 --seed 0 --out runs/s2/rsac_e --no-progress --hyperparams frame_stack=4
    eval_freq=25000 checkpoint_freq=25000
  git_commit: 551e6cb4bc370ab3c77651bb023dc02a828d7462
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
  from_run: runs/s2/rsac_e
  model: model.zip
  step: 100000
  best_eval:
    step: 0
    mean_return: 9.2833445
