"""The physics of the env's own flight against the bench's physics-only limit.

``python docs/results/bench/physics_share.py`` times 10 ``mj_step`` (one control period) from
two sets of states of the same model, in one process: the bench's limit (the hover keyframe,
taut cable at rest, the hover command) and the states a ``slungenv/Hover-v0`` episode flies
through under the bench's near-hover actions (released at 60 degrees, so the payload swings and
the cable goes slack and taut). Each period starts from a saved state (``mj_setState``, timed
alone and subtracted). The ratio of the two is the most an env figure's ``ratio_to_physics`` can
reach with no Python at all.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np

import slungenv  # noqa: F401  (registers the envs)
from slungenv.bench import _hover_actions


def _per_period(
    m: mujoco.MjModel, d: mujoco.MjData, states: list[np.ndarray], reps: int, forward: bool = False
) -> float:
    """CPU microseconds of 10 steps (and, with ``forward``, the ``mj_forward`` with which the
    env's period kernel ends: its end state's sensors) from each state."""
    spec = mujoco.mjtState.mjSTATE_INTEGRATION

    def run(step: bool) -> float:
        t = time.process_time()
        for _ in range(reps):
            for s in states:
                mujoco.mj_setState(m, d, s, spec)
                if step:
                    mujoco.mj_step(m, d, 10)
                    if forward:
                        mujoco.mj_forward(m, d)
        return time.process_time() - t

    run(True)  # warm-up
    return (run(True) - run(False)) / (reps * len(states)) * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=400, help="flown states to time from")
    ap.add_argument("--reps", type=int, default=5)
    a = ap.parse_args(argv)
    if a.states < 1 or a.reps < 1:
        ap.error(f"--states and --reps must be >= 1, got {a.states}, {a.reps}")
    env = gym.make("slungenv/Hover-v0", obs_mode="state", action_mode="motors")
    env.reset(seed=0)
    sim = env.unwrapped.sim  # the same simulator for every episode of this task
    m, d = sim.model, sim.data
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    size = mujoco.mj_stateSize(m, spec)
    acts = _hover_actions(
        env.unwrapped.action_scaling, "motors", a.states, np.random.default_rng(0)
    )
    flown = []
    for u in acts:
        s = np.empty(size)
        mujoco.mj_getState(m, d, s, spec)
        flown.append(s)
        _, _, term, trunc, _ = env.step(u)
        if term or trunc:
            env.reset(seed=len(flown))
            if env.unwrapped.sim is not sim:
                raise RuntimeError("the env rebuilt its simulator at reset")
    key = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, key, 0)
    mujoco.mj_forward(m, key)
    s = np.empty(size)
    mujoco.mj_getState(m, key, s, spec)
    hover = _per_period(m, key, [s] * len(flown), a.reps)
    flight = _per_period(m, d, flown, a.reps)
    synced = _per_period(m, d, flown, a.reps, forward=True)
    print(
        f"10 mj_step per control period: hover keyframe {hover:.1f} us, the env's flight "
        f"{flight:.1f} us (CPU); the keyframe is {hover / flight:.2f} of the flight's cost; "
        f"with the period's closing mj_forward {synced:.1f} us (the limit is "
        f"{hover / synced:.2f} of that)"
    )
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
