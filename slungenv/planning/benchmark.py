"""Planner timings: ``python -m slungenv.planning.benchmark [--repeats N] [--seed S]``.

Prints, for 5, 10 and 20 segments (random waypoints in a 6 m cube, durations 0.5-3 s): OSQP
setup + solve time, its iterations and status, the refinement time, the whole QP solve, time
allocation and time scaling, and the accuracy figures (equality residual after refinement,
cost against the direct QR solve). Medians over the repeats; wall-clock, so machine load shows.

``--large N`` instead plans one N-waypoint random walk (:func:`large`) in this process and
prints its time and peak memory as JSON; :func:`large_in_subprocess` runs it in a fresh
interpreter, so the peak RSS is the planner's, not the caller's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from typing import Any

import numpy as np

from slungenv.planning import qp
from slungenv.planning.planner import build_constraints, plan_trajectory


def run(
    segments: tuple[int, ...] = (5, 10, 20), repeats: int = 5, seed: int = 0
) -> list[dict[str, float]]:
    rng = np.random.default_rng(seed)
    rows = []
    for m in segments:
        W = rng.uniform(-3, 3, (m + 1, 3))
        T = rng.uniform(0.5, 3.0, m)
        cons = build_constraints(W)
        osqp_t, ref_t, tot_t, plan_t, iters = [], [], [], [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            sol = qp.solve_osqp(cons, T)
            tot_t.append(time.perf_counter() - t0)
            osqp_t.append(
                sol.info["osqp_setup_time"]
                + sol.info["osqp_solve_time"]
                + sol.info["osqp_polish_time"]
            )
            ref_t.append(sol.info.get("refine_time", float("nan")))
            iters.append(sol.info["iterations"])
            t0 = time.perf_counter()
            tr = plan_trajectory(W, aggressiveness=1.0)
            plan_t.append(time.perf_counter() - t0)
        direct = qp.solve_direct(cons, T)
        rows.append(
            {
                "segments": m,
                "osqp_ms": 1e3 * statistics.median(osqp_t),
                "osqp_iterations": statistics.median(iters),
                "osqp_status": sol.info["status"],
                "refine_ms": 1e3 * statistics.median(ref_t),
                "qp_total_ms": 1e3 * statistics.median(tot_t),
                "equality_residual": sol.info["residual"]["equality"],
                "cost_vs_direct": abs(sol.cost - direct.cost) / direct.cost,
                "plan_aggressive_ms": 1e3 * statistics.median(plan_t),
                "allocation_ms": 1e3 * tr.info["allocation"]["time"],
                "time_scale_ms": 1e3 * tr.info["time_scale"]["time"],
                "alpha": tr.alpha,
                "binding": tr.binding_constraint,
                "max_cable_angle_deg": float(np.degrees(tr.info["time_scale"]["max_cable_angle"])),
            }
        )
    return rows


def _peak_rss_mb() -> float | None:
    """This process's peak resident memory [MB].

    VmHWM where there is /proc: ``ru_maxrss`` survives exec on Linux, so in a subprocess it
    would include the memory of the process that forked it.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    try:
        import resource
    except ImportError:  # not on every platform
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10  # bytes there, KiB here


def random_walk(n: int, seed: int = 0) -> np.ndarray:
    """n waypoints, steps of up to 1 m horizontally and 0.3 m vertically, from (0, 0, 2)."""
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.uniform(-1, 1, (n, 3)) * [1.0, 1.0, 0.3], axis=0) + [0, 0, 2]


def large(n_waypoints: int = 1000, repeats: int = 1, seed: int = 0) -> dict[str, Any]:
    """``plan_trajectory`` of an ``n_waypoints`` :func:`random_walk` (nominal durations, time
    scaling on): wall and CPU seconds per repeat, the QP and time-scale parts of the last, and
    the process's peak RSS before and after (MB; run it in a fresh process for a clean peak)."""
    W = random_walk(n_waypoints, seed)
    plan_trajectory(W[:3])  # imports and first-call work outside the figures
    rss0 = _peak_rss_mb()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        tr = plan_trajectory(W)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    q = tr.info["qp"]
    return {
        "waypoints": int(n_waypoints),
        "plan_s": wall,
        "plan_cpu_s": cpu,
        "qp_s": q["osqp_time"] + q.get("refine_time", 0.0),
        "osqp_s": q["osqp_time"],
        "osqp_status": q["status"],
        "refine_s": q.get("refine_time"),
        "time_scale_s": tr.info["time_scale"]["time"],
        "alpha": tr.alpha,
        "binding": tr.binding_constraint,
        "rss_before_mb": rss0,
        "peak_rss_mb": _peak_rss_mb(),
    }


def large_in_subprocess(
    n_waypoints: int = 1000, repeats: int = 1, seed: int = 0, timeout: float = 900.0
) -> dict[str, Any]:
    """:func:`large` in a fresh interpreter (its peak RSS is then the planner's own)."""
    cmd = [sys.executable, "-m", "slungenv.planning.benchmark", "--large", str(n_waypoints)]
    cmd += ["--repeats", str(repeats), "--seed", str(seed)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"large planner benchmark failed: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--large", type=int, metavar="N", help="plan N waypoints, print JSON")
    args = ap.parse_args(argv)
    if args.large is not None:
        print(json.dumps(large(args.large, max(1, args.repeats), args.seed)))
        return
    for r in run(repeats=args.repeats, seed=args.seed):
        print(
            "  ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items())
        )


if __name__ == "__main__":
    main()
