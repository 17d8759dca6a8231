"""CPU time of ``env.step`` for an A/B between two commits on one warm machine.

``python docs/results/bench/step_time.py ekf motors`` prints the CPU microseconds per step of
4,000 seeded near-hover steps of ``slungenv/Hover-v0`` (the bench's actions, autoreset
included); ``--env slungenv/Waypoints-v0 --control-freq 50 state ctbr`` times the PPO
Waypoints training env; ``--vector 256`` the native vector env of 256 such worlds in this
process (wall and CPU microseconds per env-step: its physics runs on several threads). For an A/B, run it alternately in a worktree of the old commit and in this one::

    git worktree add /tmp/old fdb7cee
    for i in 1 2 3; do
      (cd /tmp/old && PYTHONPATH=. python $OLDPWD/docs/results/bench/step_time.py ekf motors)
      python docs/results/bench/step_time.py ekf motors
    done

(the bench's ratios move with this machine's physics rate between runs; alternated runs of
the same steps do not).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import slungenv  # noqa: F401  (registers the envs)
from slungenv.bench import _hover_actions


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("obs_mode", nargs="?", default="ekf")
    ap.add_argument("action_mode", nargs="?", default="motors")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--env", default="slungenv/Hover-v0", help="env id (default Hover-v0)")
    ap.add_argument("--control-freq", type=float, default=None, help="control rate [Hz]")
    ap.add_argument("--vector", type=int, default=None, metavar="N", help="vector env of N")
    a = ap.parse_args(argv)
    if a.steps < 1:
        ap.error(f"--steps must be >= 1, got {a.steps}")
    if a.vector is not None and a.vector < 1:
        ap.error(f"--vector must be >= 1, got {a.vector}")
    kw = {} if a.control_freq is None else {"control_freq": a.control_freq}
    if a.vector is not None:
        return _vector(a, kw)
    env = gym.make(a.env, obs_mode=a.obs_mode, action_mode=a.action_mode, **kw)
    acts = _hover_actions(
        env.unwrapped.action_scaling, a.action_mode, a.steps, np.random.default_rng(0)
    )
    env.reset(seed=0)

    def run(batch: np.ndarray) -> None:
        for u in batch:
            _, _, term, trunc, _ = env.step(u)
            if term or trunc:
                env.reset(seed=0)  # the same episode again (no new plan on Waypoints)

    run(acts[: max(1, a.steps // 10)])  # warm-up: compiled, loaded
    t = time.process_time()
    run(acts)
    print(f"{a.obs_mode} {a.action_mode}: {(time.process_time() - t) / a.steps * 1e6:.1f} us/step")
    env.close()
    return 0


def _vector(a: argparse.Namespace, kw: dict) -> int:
    from slungenv.envs.vector import SlungVectorEnv

    n = a.vector
    venv = SlungVectorEnv(n, env_id=a.env, obs_mode=a.obs_mode, action_mode=a.action_mode, **kw)
    k = max(2, a.steps * 4 // n)  # autoreset on: episodes end and restart inside the steps
    acts = _hover_actions(
        venv.envs[0].action_scaling, a.action_mode, k, np.random.default_rng(0), lead=(n,)
    )
    acts = np.ascontiguousarray(np.swapaxes(acts, 0, 1))
    venv.reset(seed=0)
    for u in acts[: max(1, k // 10)]:  # warm-up
        venv.step(u)
    t, c = time.perf_counter(), time.process_time()
    for u in acts:
        venv.step(u)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    print(
        f"{a.obs_mode} {a.action_mode} x{n}: {wall / (k * n) * 1e6:.1f} us/env-step wall, "
        f"{cpu / (k * n) * 1e6:.1f} CPU"
    )
    venv.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
