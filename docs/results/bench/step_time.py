"""CPU time of ``env.step`` for an A/B between two commits on one warm machine.

``python docs/results/bench/step_time.py ekf motors`` prints the CPU microseconds per step of
4,000 seeded near-hover steps of ``slungenv/Hover-v0`` (the bench's actions, autoreset
included); ``--env slungenv/Waypoints-v0 --control-freq 50 state ctbr`` times the PPO
Waypoints training env. For an A/B, run it alternately in a worktree of the old commit and in this one::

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
    a = ap.parse_args(argv)
    if a.steps < 1:
        ap.error(f"--steps must be >= 1, got {a.steps}")
    kw = {} if a.control_freq is None else {"control_freq": a.control_freq}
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


if __name__ == "__main__":
    raise SystemExit(main())
