"""Where an env step's time goes: wall microseconds per step spent in the main calls of the
closed loop, inclusive (a call's time contains the calls it makes), over 4,000 seeded
near-hover steps of ``slungenv/Hover-v0``::

    python docs/results/bench/profile_step.py ekf motors

Each listed function is wrapped with a timer (about 0.3-1 us of overhead per call, so the
figures are upper bounds); the total at the top is with the wrappers on. For the numba
compile time per kernel, ``--compile`` runs the same steps once in a fresh numba cache
directory and lists each compiled function's exclusive compile time (``numba.core.event``).
"""

from __future__ import annotations

import argparse
import collections
import functools
import os
import sys
import tempfile
import time
from typing import Any

import numpy as np


def _wrap(acc: dict, cnt: collections.Counter, obj: Any, name: str, label: str) -> None:
    f = getattr(obj, name)

    @functools.wraps(f)
    def timed(*a: Any, **k: Any) -> Any:
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            acc[label] += time.perf_counter() - t
            cnt[label] += 1

    setattr(obj, name, timed)


def profile(obs_mode: str, action_mode: str, steps: int) -> None:
    import gymnasium as gym

    import slungenv  # noqa: F401  (registers the envs)
    import slungenv.envs.base as B
    import slungenv.estimation.estimator as E
    import slungenv.estimation.loop as L
    import slungenv.sim as S
    import slungenv.world.core as C
    from slungenv.bench import _hover_actions
    from slungenv.sensors.measurement import CameraSensor

    acc: dict = collections.defaultdict(float)
    cnt: collections.Counter = collections.Counter()
    for obj, name in [
        (B.SlungEnv, "step"), (B.SlungEnv, "_observe"), (B.SlungEnv, "_info"),
        (B, "output_record"), (B, "check_action"), (B, "step_tail"),
        (B, "build_observation"), (C.World, "_end_period"), (C.World, "estimate"),
        (S.Simulator, "period_call"), (S.Simulator, "period_end"), (L.EstimatorSource, "__call__"),
        (L.EstimatorSource, "_replay"), (L.EstimatorSource, "_sense_recorded"),
        (L, "replay_kernel"), (L, "record_kernel"), (E.PayloadEstimator, "after_predict"),
        (E.PayloadEstimator, "estimate"), (CameraSensor, "capture_geometry"),
    ]:  # fmt: skip
        _wrap(acc, cnt, obj, name, f"{getattr(obj, '__name__', obj)}.{name}")
    env = gym.make("slungenv/Hover-v0", obs_mode=obs_mode, action_mode=action_mode)
    acts = _hover_actions(
        env.unwrapped.action_scaling, action_mode, steps, np.random.default_rng(0)
    )
    env.reset(seed=0)

    def run(batch: np.ndarray) -> None:
        for u in batch:
            _, _, term, trunc, _ = env.step(u)
            if term or trunc:
                env.reset(seed=0)

    run(acts[: max(1, steps // 10)])  # warm-up: compiled, loaded
    acc.clear()
    cnt.clear()
    t = time.perf_counter()
    run(acts)
    total = time.perf_counter() - t
    print(f"{obs_mode}/{action_mode}: {total / steps * 1e6:.1f} us per step (wrappers on)")
    for label, v in sorted(acc.items(), key=lambda kv: -kv[1]):
        print(
            f"  {label:42s} {v / steps * 1e6:7.1f} us/step  {cnt[label] / steps:5.2f} calls/step"
            f"  {v / cnt[label] * 1e6:7.1f} us/call"
        )


def compile_profile(obs_mode: str, action_mode: str) -> None:
    from numba.core import event

    excl: dict = collections.defaultdict(float)
    sigs: collections.Counter = collections.Counter()
    stack: list = []

    class Listener(event.Listener):
        def on_start(self, ev: Any) -> None:
            d = ev.data.get("dispatcher")
            name = f"{d.py_func.__module__}.{d.py_func.__qualname__}" if d else "?"
            stack.append((name, time.perf_counter()))

        def on_end(self, ev: Any) -> None:
            name, t0 = stack.pop()
            dt = time.perf_counter() - t0
            excl[name] += dt
            sigs[name] += 1
            if stack:
                excl[stack[-1][0]] -= dt

    event.register("numba:compile", Listener())
    import gymnasium as gym

    import slungenv  # noqa: F401

    t = time.perf_counter()
    env = gym.make("slungenv/Hover-v0", obs_mode=obs_mode, action_mode=action_mode)
    sc = env.unwrapped.action_scaling
    a = sc.from_thrusts(np.full(4, sc.params.hover_thrust / 4)).astype(np.float32)
    env.reset(seed=0)
    for _ in range(50):
        env.step(a)
    print(f"first use {time.perf_counter() - t:.2f} s, {len(excl)} functions, "
          f"{sum(sigs.values())} compilations")  # fmt: skip
    for name, v in sorted(excl.items(), key=lambda kv: -kv[1]):
        print(f"  {v:6.2f} s  {sigs[name]:2d} signature(s)  {name}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("obs_mode", nargs="?", default="ekf")
    ap.add_argument("action_mode", nargs="?", default="motors")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--compile", action="store_true", help="numba compile time per kernel")
    a = ap.parse_args(argv)
    if a.steps < 1:
        ap.error(f"--steps must be >= 1, got {a.steps}")
    if a.compile and "NUMBA_CACHE_DIR" not in os.environ:  # a cold cache, in a fresh process
        with tempfile.TemporaryDirectory() as d:
            env = dict(os.environ, NUMBA_CACHE_DIR=d)
            args = [sys.executable, __file__, a.obs_mode, a.action_mode, "--compile"]
            import subprocess

            return subprocess.run(args, env=env, check=False).returncode
    if a.compile:
        compile_profile(a.obs_mode, a.action_mode)
    else:
        profile(a.obs_mode, a.action_mode, a.steps)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
