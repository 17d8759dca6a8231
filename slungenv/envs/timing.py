"""Single-env step rate per observation and action mode (``python -m slungenv.envs.timing``).

Each run steps one ``gym.make`` env (all wrappers on) for ``--steps`` steps with a hover action
(motors at hover thrust, ctbr/wrench hover collective and zero rates/moments, residual zeros, so
the expert flies), resetting when an episode ends, and prints steps per second of wall time
and per CPU second of the process (rendering in ``obs_mode="image"`` is mostly CPU here:
software OpenGL).
The residual mode includes its expert; no policy is evaluated otherwise.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np


def hover_action(env: Any) -> np.ndarray:
    """The action that commands hover thrust and nothing else in the env's action mode."""
    u = env.unwrapped
    sc, p = u.action_scaling, u.nominal_params
    mode = u.action_mode
    if mode == "motors":
        return sc.from_thrusts(np.full(4, p.hover_thrust / 4)).astype(np.float32)
    if mode in ("ctbr", "wrench"):
        return sc.from_wrench(p.hover_thrust, np.zeros(3)).astype(np.float32)
    return np.zeros(4, dtype=np.float32)


def steps_per_second(env_id: str, steps: int, **kwargs: Any) -> tuple[float, float]:
    """Step rate of ``gym.make(env_id, **kwargs)`` over ``steps`` steps, per wall-clock second
    and per CPU second of this process (the latter is robust to a shared machine)."""
    import gymnasium as gym

    import slungenv  # noqa: F401  (registers the ids)

    env = gym.make(env_id, **kwargs)
    a = hover_action(env)
    env.reset(seed=0)
    for _ in range(20):  # warm-up (caches, renderers)
        env.step(a)
    env.reset(seed=1)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    return steps / dt, steps / dc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="slungenv/Swing-v0")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--obs-modes", nargs="+", default=["state", "ekf"])
    ap.add_argument("--action-modes", nargs="+", default=["motors", "ctbr", "wrench", "residual"])
    ap.add_argument("--image-steps", type=int, default=100, help="steps for obs_mode image")
    args = ap.parse_args(argv)
    rows = []
    for om in args.obs_modes:
        for am in args.action_modes:
            n = args.image_steps if om == "image" else args.steps
            wall, cpu = steps_per_second(args.env, n, obs_mode=om, action_mode=am)
            rows.append(
                {
                    "env": args.env,
                    "obs_mode": om,
                    "action_mode": am,
                    "steps": n,
                    "steps_per_s": round(wall, 1),
                    "steps_per_cpu_s": round(cpu, 1),
                }
            )
            print(
                f"{args.env:24s} {om:6s} {am:9s} {wall:9.1f} steps/s  {cpu:9.1f} steps/CPU-s",
                flush=True,
            )
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
