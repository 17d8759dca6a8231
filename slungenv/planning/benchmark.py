"""Planner timings: ``python -m slungenv.planning.benchmark [--repeats N] [--seed S]``.

Prints, for 5, 10 and 20 segments (random waypoints in a 6 m cube, durations 0.5-3 s): OSQP
setup + solve time, its iterations and status, the refinement time, the whole QP solve, time
allocation and time scaling, and the accuracy figures (equality residual after refinement,
cost against the direct QR solve). Medians over the repeats; wall-clock, so machine load shows.
"""

from __future__ import annotations

import argparse
import statistics
import time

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


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    for r in run(repeats=args.repeats, seed=args.seed):
        print(
            "  ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items())
        )


if __name__ == "__main__":
    main()
