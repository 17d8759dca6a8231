"""CPU time of ``env.step`` for an A/B between two commits on one warm machine.

``python docs/results/bench/step_time.py ekf motors`` prints the CPU microseconds per step of
4,000 seeded near-hover steps of ``slungenv/Hover-v0`` (the bench's actions, autoreset
included). For an A/B, run it alternately in a worktree of the old commit and in this one::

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
    a = ap.parse_args(argv)
    if a.steps < 1:
        ap.error(f"--steps must be >= 1, got {a.steps}")
    env = gym.make("slungenv/Hover-v0", obs_mode=a.obs_mode, action_mode=a.action_mode)
    acts = _hover_actions(
        env.unwrapped.action_scaling, a.action_mode, a.steps, np.random.default_rng(0)
    )
    env.reset(seed=0)

    def run(batch: np.ndarray) -> None:
        for u in batch:
            _, _, term, trunc, _ = env.step(u)
            if term or trunc:
                env.reset()

    run(acts[: max(1, a.steps // 10)])  # warm-up: compiled, loaded
    t = time.process_time()
    run(acts)
    print(f"{a.obs_mode} {a.action_mode}: {(time.process_time() - t) / a.steps * 1e6:.1f} us/step")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
