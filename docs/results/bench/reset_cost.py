"""What a task pool (``task_pool=K``) saves on the Waypoints PPO training env.

The env of the published Waypoints recipe (``slungenv/Waypoints-v0``, state, ctbr at 50 Hz,
aggressiveness drawn in [0.75, 1]) is timed twice: without a pool (every reset plans a new
course) and with ``--pool K`` (every entry planned once first, then the steady state)::

    python docs/results/bench/reset_cost.py            # K = 16
    python docs/results/bench/reset_cost.py --pool 64

Prints the CPU milliseconds of 10 resets with fresh seeds each way, and the env steps per CPU
second of ``--steps`` steps flown with noisy hover actions (30 % action noise: the episodes end
early, as early in training, so resets weigh as they do then), resets included.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import slungenv  # noqa: F401  (registers the envs)


def _env(pool: int | None) -> gym.Env:
    return gym.make(
        "slungenv/Waypoints-v0", obs_mode="state", action_mode="ctbr", control_freq=50,
        aggressiveness=(0.75, 1.0), task_pool=pool,
    )  # fmt: skip


def _run(env: gym.Env, steps: int, seed: int) -> tuple[float, int]:
    """Steps per CPU second and episodes of ``steps`` noisy hover steps (resets included)."""
    u = env.unwrapped
    hover = u.action_scaling.from_rates(u.params.hover_thrust, np.zeros(3))
    rng = np.random.default_rng(0)
    env.reset(seed=seed)
    episodes, t = 0, time.process_time()
    for _ in range(steps):
        a = np.clip(hover + 0.3 * rng.standard_normal(4), -1, 1).astype(np.float32)
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            episodes += 1
            env.reset(seed=seed + episodes)
    return steps / (time.process_time() - t), episodes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pool", type=int, default=16, help="task_pool K (default 16)")
    ap.add_argument("--steps", type=int, default=6000)
    a = ap.parse_args(argv)
    if a.pool < 1 or a.steps < 1:
        ap.error(f"--pool and --steps must be >= 1, got {a.pool}, {a.steps}")
    for pool in (None, a.pool):
        env = _env(pool)
        env.reset(seed=0)  # compiled, loaded
        if pool is not None:
            for s in range(20 * pool):  # every entry drawn (and planned) before timing
                env.reset(seed=10_000 + s)
        ms = []
        for s in range(10):
            t = time.process_time()
            env.reset(seed=20_000 + s)
            ms.append((time.process_time() - t) * 1e3)
        rate, episodes = _run(env, a.steps, 30_000)
        print(
            f"task_pool={pool}: reset {min(ms):.1f}-{max(ms):.1f} ms (10 resets); "
            f"{rate:,.0f} steps/s over {a.steps} steps, {episodes} episodes"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
