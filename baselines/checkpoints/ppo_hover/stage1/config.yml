algo: ppo
env_id: slungenv/Hover-v0
out: baselines/checkpoints/ppo_hover/stage1
timesteps: 5000000
seed: 1
residual: false
env_kwargs:
  obs_mode: state
  action_mode: ctbr
  control_freq: 50.0
  reward_weights:
    proximity: 1.0
    tracking: 2.0
    proximity_cap: 2.0
  release_angle_deg:
  - 0
  - 60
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
threads: 1
device: cpu
progress_bar: false
meta:
  written: '2026-12-13T05:56:42+00:00'
  command: 'python -m train --algo ppo --env slungenv/Hover-v0 --env-kwargs release_angle_deg=[0,60]
    reward_weights={tracking: 2.0, proximity: 1.0, proximity_cap: 2.0} --hyperparams
    eval_env_kwargs={release_angle_deg: 60} eval_episodes=20 gamma=0.995 policy_kwargs={net_arch:
    [128, 128], activation_fn: tanh, log_std_init: -2.0} --n-envs 4 --vec-env dummy
    --timesteps 5000000 --seed 1 --out runs/s3/ppo_hover_cur --no-progress'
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
      - 5
    selection:
    - - 1000
      - 1050
    - - 100001
      - 100002
published:
  from_run: runs/s3/ppo_hover_cur
  model: checkpoints/model_2100000_steps.zip (with the statistics saved at that step)
  step: 2100000
  note: 'stage 1 of ppo_hover: the checkpoint its fine-tune started from (init_from),
    not this run''s best. The run went on to 3.43M steps (summary.json, eval/evaluations.npz);
    its best evaluation return was at 2.6M.'
