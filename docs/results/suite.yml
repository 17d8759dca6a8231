# Published results: every policy on the same seeded episodes of each task.
# Regenerate (from the repository root):
#   python -m slungenv evaluate --suite docs/results/suite.yml --out docs/results
# Policies: "expert" is the payload cascade run as the residual env's base with zero
# correction (bit-identical to `slungenv fly`), "payload-unaware" the SE(3) baseline on the
# lumped mass; "expert, true model" the expert told each episode's drawn payload mass and cable
# length (privileged: the bound of what a correction of the nominal expert could win); the RL
# checkpoints bring their own observation/action mode and control rate. "adaptive expert" is
# the same cascade on the payload mass and cable length it identifies in flight (the residual
# env's adaptive base, expert="adaptive", with zero correction).
# Observations are the ground truth (obs_mode: state), except the tasks marked "ekf": the
# camera + EKF observation (IMU, mocap pose, fisheye camera, payload EKF).
seed: 1000
episodes: 50
env_kwargs: {obs_mode: state}
columns: [expert, adaptive expert, "expert, true model", payload-unaware, PPO, SAC, residual SAC]
tasks:
  Hover:
    env: slungenv/Hover-v0
    policies:
      expert: {spec: expert, env_kwargs: {action_mode: residual}}
      payload-unaware: quad
      PPO: baselines/checkpoints/ppo_hover
      SAC: baselines/checkpoints/sac_hover
  Waypoints:
    env: slungenv/Waypoints-v0
    policies:
      expert: {spec: expert, env_kwargs: {action_mode: residual}}
      adaptive expert: {spec: adaptive, env_kwargs: {action_mode: residual}}
      payload-unaware: quad
      PPO: baselines/checkpoints/ppo_waypoints
      SAC: baselines/checkpoints/sac_waypoints
  Waypoints, mismatch:
    env: slungenv/Waypoints-v0
    mismatch: true
    policies:
      expert: {spec: expert, env_kwargs: {action_mode: residual}}
      adaptive expert: {spec: adaptive, env_kwargs: {action_mode: residual}}
      expert, true model: {spec: expert-oracle, env_kwargs: {action_mode: motors}}
      payload-unaware: quad
      residual SAC: baselines/checkpoints/rsac_waypoints_mismatch
  Waypoints, ekf:
    env: slungenv/Waypoints-v0
    env_kwargs: {obs_mode: ekf}
    policies:
      expert: {spec: expert, env_kwargs: {action_mode: residual}}
      adaptive expert: {spec: adaptive, env_kwargs: {action_mode: residual}}
  Waypoints, mismatch, ekf:
    env: slungenv/Waypoints-v0
    env_kwargs: {obs_mode: ekf}
    mismatch: true
    policies:
      expert: {spec: expert, env_kwargs: {action_mode: residual}}
      adaptive expert: {spec: adaptive, env_kwargs: {action_mode: residual}}
      expert, true model: {spec: expert-oracle, env_kwargs: {action_mode: motors}}
