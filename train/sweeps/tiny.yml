# A tiny sweep (seconds per run): 2 learning rates x 2 seeds of PPO on Hover-v0, short
# episodes, a small network. `python -m train sweep --config train/sweeps/tiny.yml --out
# runs/sweep_tiny`; format and outputs: train/sweep.py.
algo: ppo
env: slungenv/Hover-v0
timesteps: 64
n_envs: 1
seeds: [0, 1]
env_kwargs: {obs_mode: state, max_episode_steps: 20}
eval_freq: 32
eval_episodes: 1
hyperparams:                     # common to every configuration
  n_steps: 32
  batch_size: 32
  n_epochs: 1
  policy_kwargs: {net_arch: [8]}
grid:
  lr3e-4: {learning_rate: 3.0e-4}
  lr1e-3: {learning_rate: 1.0e-3}
