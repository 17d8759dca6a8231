# Published results: every policy on the same seeded episodes of each task.
# Regenerate (from the repository root):
#   python -m slungenv evaluate --suite docs/results/suite.yml --out docs/results
# Held out (slungenv.protocol): the episodes are seeds 500000-500099 of the test range, which no
# checkpoint was trained or selected on (each checkpoint's config.yml records its train and
# selection seeds, meta.seeds; evaluate --suite refuses an overlap, tests/test_protocol.py).
# Policies: "expert" is the payload cascade run as the residual env's base with zero
# correction (bit-identical to `slungenv fly`), "payload-unaware" the SE(3) baseline on the
# lumped mass; "expert, true model" the expert told each episode's drawn payload mass and cable
# length (privileged: the bound of what a correction of the nominal expert could win); the RL
# checkpoints bring their own observation/action mode and control rate, except where a policy's
# own env_kwargs give obs_mode (a state-trained policy flown on the camera EKF: the sensing
# gap). "adaptive expert" is the same cascade on the payload mass and cable length it
# identifies in flight (the residual env's adaptive base, expert="adaptive", zero correction).
# An entry with `specs` is one recipe over several training seeds (one checkpoint each).
# Observations are the ground truth (obs_mode: state), except the tasks marked "ekf": the
# camera + EKF observation (IMU, mocap pose, fisheye camera, payload EKF).
seed: 500000
episodes: 100
env_kwargs: {obs_mode: state}
columns: [expert, adaptive expert, "expert, true model", payload-unaware, PPO, "PPO, ref. state init", PPO ekf-trained, "PPO ekf-trained, lr 1e-4", SAC, residual SAC, residual SAC ekf-trained, residual SAC ekf fine-tuned]
tasks:
  Hover:
    env: slungenv/Hover-v0
    policies:
      expert: {spec: expert, env_kwargs: {action_mode: residual}}
      payload-unaware: quad
      PPO: baselines/checkpoints/ppo_hover
      SAC: baselines/checkpoints/sac_hover
  Hover, ekf:
    env: slungenv/Hover-v0
    env_kwargs: {obs_mode: ekf}
    policies:
      expert: {spec: expert, env_kwargs: {action_mode: residual}}
      PPO: {spec: baselines/checkpoints/ppo_hover, env_kwargs: {obs_mode: ekf}}
      PPO ekf-trained:
        specs: [baselines/checkpoints/ppo_hover_ekf/seed20, baselines/checkpoints/ppo_hover_ekf/seed30, baselines/checkpoints/ppo_hover_ekf/seed40]
      PPO ekf-trained, lr 1e-4:
        specs: [baselines/checkpoints/ppo_hover_ekf_lr1e-4/seed20, baselines/checkpoints/ppo_hover_ekf_lr1e-4/seed30, baselines/checkpoints/ppo_hover_ekf_lr1e-4/seed40]
  Waypoints:
    env: slungenv/Waypoints-v0
    policies:
      expert: {spec: expert, env_kwargs: {action_mode: residual}}
      adaptive expert: {spec: adaptive, env_kwargs: {action_mode: residual}}
      payload-unaware: quad
      PPO:
        specs: [baselines/checkpoints/ppo_waypoints/seed11, baselines/checkpoints/ppo_waypoints/seed12, baselines/checkpoints/ppo_waypoints/seed13]
      PPO, ref. state init:
        specs: [baselines/checkpoints/ppo_waypoints_rsi/seed61, baselines/checkpoints/ppo_waypoints_rsi/seed62, baselines/checkpoints/ppo_waypoints_rsi/seed63]
      SAC: baselines/checkpoints/sac_waypoints
  Waypoints, mismatch:
    env: slungenv/Waypoints-v0
    mismatch: true
    policies:
      expert: {spec: expert, env_kwargs: {action_mode: residual}}
      adaptive expert: {spec: adaptive, env_kwargs: {action_mode: residual}}
      expert, true model: {spec: expert-oracle, env_kwargs: {action_mode: motors}}
      payload-unaware: quad
      residual SAC:
        specs: [baselines/checkpoints/rsac_waypoints_mismatch, baselines/checkpoints/rsac_waypoints_mismatch/seed17, baselines/checkpoints/rsac_waypoints_mismatch/seed27]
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
      residual SAC:
        specs: [baselines/checkpoints/rsac_waypoints_mismatch, baselines/checkpoints/rsac_waypoints_mismatch/seed17, baselines/checkpoints/rsac_waypoints_mismatch/seed27]
        env_kwargs: {obs_mode: ekf}
      residual SAC ekf-trained:
        specs: [baselines/checkpoints/rsac_waypoints_mismatch_ekf/seed7, baselines/checkpoints/rsac_waypoints_mismatch_ekf/seed17, baselines/checkpoints/rsac_waypoints_mismatch_ekf/seed27]
      residual SAC ekf fine-tuned:
        specs: [baselines/checkpoints/rsac_waypoints_mismatch_ekf_ft/seed7, baselines/checkpoints/rsac_waypoints_mismatch_ekf_ft/seed17, baselines/checkpoints/rsac_waypoints_mismatch_ekf_ft/seed27]
