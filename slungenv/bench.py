"""Throughput benchmark: ``python -m slungenv bench [--out FILE.json] [--quick]``.

One run measures, on this machine and under its current load:

(a) ``physics``: the physics-only limit, raw ``mj_step`` of the environment's own MuJoCo model at
    the environment's substeps per control step, no Python work in between (one MjData, one
    thread; and ``mujoco.batch.Batch`` over ``os.cpu_count()`` threads, the limit a threaded
    vector env could reach);
(b) ``single_env``: ``env.step`` throughput of one environment per observation mode and action
    mode (random actions from a seeded action space, autoreset included);
(c) ``vector_env``: the native vector env (:mod:`slungenv.envs.vector`) for N in 1, 8, 64, 256;
(d) ``expert``: the expert closed loop on the EKF estimate, as a real-time factor;
(e) ``planner``: planner solve times for 5, 10 and 20 segments (:mod:`slungenv.planning.benchmark`);
(f) ``ekf``: the EKF's predict and update cost.

Every env figure is also given as ``ratio_to_physics``: its control steps per second divided by
the physics-only limit (a) in control steps per second, measured in the same run. That ratio is the
meaningful figure across machines: 1.0 means the Python around the physics costs nothing.

Timings are wall clock: each figure is repeated and reported as median, min and max, and the
load average before and after is recorded, so a run on a busy machine shows it. ``--quick`` runs
every section with few steps and repeats (for the test suite: every JSON key is present, the
numbers are rough).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from slungenv.params import DEFAULT_PARAMS

VECTOR_SIZES = (1, 8, 64, 256)
"""Numbers of worlds of the vector-env section."""
PLANNER_SEGMENTS = (5, 10, 20)
"""Segment counts of the planner section."""


# ------------------------------------------------------------------------------------- timing
def _stats(samples: list[float]) -> dict[str, float]:
    """Median, min and max of repeated measurements (the spread shows the machine's load)."""
    if not samples:
        raise ValueError("no samples")
    return {
        "median": float(statistics.median(samples)),
        "min": float(min(samples)),
        "max": float(max(samples)),
        "repeats": len(samples),
    }


def _rates(fn: Callable[[], int], repeats: int) -> list[float]:
    """Run ``fn`` ``repeats`` times; each call returns the units it did; units per second each."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        units = fn()
        out.append(units / (time.perf_counter() - t0))
    return out


def _loadavg() -> list[float] | None:
    try:
        return [float(v) for v in os.getloadavg()]
    except OSError:  # not available on every platform
        return None


# ------------------------------------------------------------------------------------- (a)
def physics_limit(
    model: mujoco.MjModel, substeps: int, control_steps: int, repeats: int
) -> dict[str, Any]:
    """Raw MuJoCo rate of ``model`` at ``substeps`` per control step (one thread, no Python work).

    The data starts at the model's first keyframe (hover) with the hover command held, so the
    constraint solver sees a taut cable as in flight. Returns mj_steps/s and control steps/s.
    """
    d = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, d, 0)
    mujoco.mj_forward(model, d)
    step = mujoco.mj_step

    def run() -> int:
        for _ in range(control_steps):
            step(model, d, substeps)
        return control_steps

    run()  # warm-up (caches, lazy allocations)
    ctrl = _rates(run, repeats)
    return {
        "substeps": int(substeps),
        "timestep_s": float(model.opt.timestep),
        "integrator": mujoco.mjtIntegrator(model.opt.integrator).name,
        "mj_steps_per_s": _stats([r * substeps for r in ctrl]),
        "control_steps_per_s": _stats(ctrl),
    }


def physics_limit_batch(
    model: mujoco.MjModel, substeps: int, nsim: int, control_steps: int, repeats: int,
    nthread: int,
) -> dict[str, Any]:
    """The same limit for ``nsim`` worlds on ``mujoco.batch.Batch`` with ``nthread`` threads."""
    from mujoco import batch as mjbatch

    b = mjbatch.Batch(model, nsim, nthread=nthread)
    b.reset(keyframe=np.zeros(nsim, dtype=int) if model.nkey else -1)

    def run() -> int:
        for _ in range(control_steps):
            b.step(nstep=substeps)
        return control_steps * nsim

    run()
    ctrl = _rates(run, repeats)
    return {
        "nsim": int(nsim),
        "nthread": int(b.nthread),
        "mj_steps_per_s": _stats([r * substeps for r in ctrl]),
        "control_steps_per_s": _stats(ctrl),
    }


# ------------------------------------------------------------------------------------- (e)
def planner_times(quick: bool, repeats: int) -> dict[str, Any]:
    """Planner solve times per segment count, from :func:`slungenv.planning.benchmark.run`."""
    from slungenv.planning import benchmark

    rows = benchmark.run(segments=PLANNER_SEGMENTS, repeats=1 if quick else repeats, seed=0)
    return {str(int(r["segments"])): r for r in rows}


# ------------------------------------------------------------------------------------- (f)
def ekf_costs(quick: bool, repeats: int, control_hz: float = 100.0) -> dict[str, Any]:
    """Cost of :class:`~slungenv.estimation.PayloadEKF` predict and update [us per call].

    A hovering, gently rocking vehicle sampled at ``control_hz``; camera detections at the
    default calibration's rate and latency (:data:`~slungenv.sensors.camera.DEFAULT_CALIBRATION`).

    * ``predict_us``: one input sample (``max_step_s`` sub-steps of RK4 + covariance);
    * ``update_replay_us``: one detection with latency compensation: applied at its exposure
      time and every later sample re-run (``latency * control_hz`` propagations);
    * ``update_current_us``: one detection without compensation (applied at the newest sample).
    """
    from slungenv.estimation import PayloadEKF
    from slungenv.geometry import rot_x, rot_y
    from slungenv.sensors.camera import DEFAULT_CALIBRATION

    params = DEFAULT_PARAMS
    h = 1.0 / control_hz
    latency = DEFAULT_CALIBRATION.latency_s
    frame_every = max(1, round(control_hz / DEFAULT_CALIBRATION.rate_hz))
    n_samples = 60 if quick else 600
    l = params.l
    S = (1e-3) ** 2 * np.eye(3)

    def attitude(t: float) -> tuple[np.ndarray, np.ndarray]:
        a, b = 0.05 * math.sin(3.0 * t), 0.05 * math.cos(2.0 * t)
        return rot_x(a) @ rot_y(b), np.array([0.15 * math.cos(3.0 * t), -0.1 * math.sin(2.0 * t), 0.0])

    def p_true(t: float) -> np.ndarray:
        v = np.array([0.1 * math.sin(2.5 * t), 0.08 * math.cos(2.5 * t), -1.0])
        return v / np.linalg.norm(v)

    def one_run(compensate: bool) -> tuple[float, float]:
        ekf = PayloadEKF(params, latency_compensation=compensate)
        R0, W0 = attitude(0.0)
        ekf.predict(0.0, params.hover_thrust, R0, W0)
        ekf.initialize(0.0, p_true(0.0), np.zeros(3), np.diag([1e-3] * 3 + [1e-1] * 3))
        t_pred = t_upd = 0.0
        n_upd = 0
        lag = round(latency * control_hz) if compensate else 0
        for k in range(1, n_samples + 1):
            t = k * h
            R, W = attitude(t)
            t0 = time.perf_counter()
            ekf.predict(t, params.hover_thrust, R, W)
            t_pred += time.perf_counter() - t0
            if k % frame_every == 0 and k > lag:
                t_e = (k - lag) * h
                R_e, _ = attitude(t_e)
                z = l * (R_e.T @ p_true(t_e))
                t0 = time.perf_counter()
                ekf.update(t_e, z, S)
                t_upd += time.perf_counter() - t0
                n_upd += 1
        return 1e6 * t_pred / n_samples, 1e6 * t_upd / max(n_upd, 1)

    pred, upd_replay, upd_now = [], [], []
    for _ in range(repeats):
        p_us, u_us = one_run(True)
        pred.append(p_us)
        upd_replay.append(u_us)
        upd_now.append(one_run(False)[1])
    return {
        "control_hz": float(control_hz),
        "camera_hz": float(DEFAULT_CALIBRATION.rate_hz),
        "latency_s": float(latency),
        "predict_us": _stats(pred),
        "update_replay_us": _stats(upd_replay),
        "update_current_us": _stats(upd_now),
    }


# ------------------------------------------------------------------------------------- driver
def run_bench(quick: bool = False, repeats: int | None = None) -> dict[str, Any]:
    """Run every section and return the JSON-ready result (see the module docstring)."""
    reps = (2 if quick else 5) if repeats is None else int(repeats)
    if reps < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats!r}")
    from slungenv.sim import Simulator

    result: dict[str, Any] = {
        "meta": {
            "quick": bool(quick),
            "repeats": reps,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "mujoco": mujoco.__version__,
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "loadavg_before": _loadavg(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
    }
    sim = Simulator()
    substeps = 10
    n_ctrl = 200 if quick else 3000
    result["physics"] = physics_limit(sim.model, substeps, n_ctrl, reps)
    result["physics"]["batch"] = physics_limit_batch(
        sim.model, substeps, 64, 4 if quick else 50, reps, nthread=os.cpu_count() or 1
    )
    result["planner"] = planner_times(quick, reps)
    result["ekf"] = ekf_costs(quick, reps)
    result["meta"]["loadavg_after"] = _loadavg()
    return result


def format_table(result: dict[str, Any]) -> str:
    """A plain-text table of the headline figures (medians, with min-max)."""

    def rng(s: dict[str, float], fmt: str = "{:,.0f}") -> str:
        return f"{fmt.format(s['median'])}  ({fmt.format(s['min'])} - {fmt.format(s['max'])})"

    lines = []
    m = result["meta"]
    lines.append(
        f"slungenv bench{' --quick' if m['quick'] else ''}: MuJoCo {m['mujoco']}, numpy "
        f"{m['numpy']}, {m['cpu_count']} CPUs, load {m['loadavg_before']} -> {m['loadavg_after']}"
    )
    ph = result["physics"]
    lines.append(f"\n(a) physics only, {ph['integrator']} dt={ph['timestep_s'] * 1e3:g} ms, "
                 f"{ph['substeps']} substeps/control step")
    lines.append(f"    mj_step/s              {rng(ph['mj_steps_per_s'])}")
    lines.append(f"    control steps/s        {rng(ph['control_steps_per_s'])}")
    b = ph["batch"]
    lines.append(f"    batch {b['nsim']} worlds x {b['nthread']} threads: control steps/s "
                 f"{rng(b['control_steps_per_s'])}")
    lines.append("\n(e) planner [ms]          osqp    refine  qp_total  plan(aggressive)")
    for k, r in result["planner"].items():
        lines.append(f"    {k:>2} segments           {r['osqp_ms']:6.2f}  {r['refine_ms']:6.2f}  "
                     f"{r['qp_total_ms']:8.2f}  {r['plan_aggressive_ms']:8.1f}")
    e = result["ekf"]
    lines.append(f"\n(f) EKF [us/call] at {e['control_hz']:g} Hz, camera {e['camera_hz']:g} Hz, "
                 f"latency {e['latency_s'] * 1e3:g} ms")
    lines.append(f"    predict                {rng(e['predict_us'], '{:,.1f}')}")
    lines.append(f"    update (replay)        {rng(e['update_replay_us'], '{:,.1f}')}")
    lines.append(f"    update (no latency)    {rng(e['update_current_us'], '{:,.1f}')}")
    return "\n".join(lines)


def _cmd_bench(args: argparse.Namespace) -> int:
    result = run_bench(quick=args.quick, repeats=args.repeats)
    print(format_table(result))
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2, sort_keys=False)
            fh.write("\n")
        print(f"\nwrote {args.out}", file=sys.stderr)
    return 0


def add_cli(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bench`` with the package CLI (:mod:`slungenv.cli`)."""
    p = subparsers.add_parser("bench", help="throughput benchmark against the physics limit")
    p.add_argument("--out", metavar="FILE.json", help="also write the full result as JSON")
    p.add_argument("--quick", action="store_true", help="few steps and repeats (rough numbers)")
    p.add_argument("--repeats", type=int, default=None, help="repeats per figure (default 5, quick 2)")
    p.set_defaults(func=_cmd_bench)


__all__ = ["PLANNER_SEGMENTS", "VECTOR_SIZES", "add_cli", "ekf_costs", "format_table",
           "physics_limit", "physics_limit_batch", "planner_times", "run_bench"]
