"""Wall time of the published suite on each evaluation backend, and the Ray task overhead.

Runs ``evaluate --suite docs/results/suite.yml --episodes E`` (every task and policy, E episodes
each) on ``local`` with 1 and 2 worker processes and on ``ray`` (a local instance) with 1 and 2
CPUs, checks that every run gives the same episode rows, and times an empty Ray task and an
empty local-process job (the per-job cost the backend adds, the figure that decides scaling on a
cluster). Ray's start and stop are timed apart (they are paid once per command).

    python docs/results/bench/dist.py --episodes 10 --out docs/results/bench/dist.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent.parent
SUITE = ROOT / "docs" / "results" / "suite.yml"


def _noop(x: int) -> int:
    return x


def suite_wall(backend: str, workers: int, episodes: int) -> tuple[float, str]:
    from slungenv.evaluate import run_suite

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run_suite(SUITE, d, episodes=episodes, progress=False, backend=backend, workers=workers)
        wall = time.perf_counter() - t0
        rows = json.loads((Path(d) / "results.json").read_text())
    key = json.dumps(rows["episodes"], sort_keys=True)
    return wall, key


def ray_overhead(n: int) -> dict[str, float]:
    import ray

    from slungenv.dist import _call

    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    start = time.perf_counter() - t0
    task = ray.remote(num_cpus=1)(_call)
    ray.get([task.remote(_noop, i) for i in range(20)])  # warm the workers
    t0 = time.perf_counter()
    ray.get([task.remote(_noop, i) for i in range(n)])
    per = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for i in range(50):  # one at a time: the latency of a round trip
        ray.get(task.remote(_noop, i))
    lat = (time.perf_counter() - t0) / 50
    t0 = time.perf_counter()
    ray.shutdown()
    stop = time.perf_counter() - t0
    return {
        "start_s": start,
        "stop_s": stop,
        "per_task_ms_batch": 1e3 * per,
        "round_trip_ms": 1e3 * lat,
    }


def _ratio(runs: dict[str, float], a: str, b: str) -> float | None:
    return runs[a] / runs[b] if a in runs and b in runs else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10, help="episodes per policy (the suite: 50)")
    ap.add_argument(
        "--runs",
        nargs="+",
        default=["local/1", "local/2", "ray/1", "ray/2"],
        help="backend/workers pairs to time",
    )
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    sys.path.insert(0, str(ROOT))
    os.chdir(ROOT)  # the suite's checkpoint paths are relative to the repository root
    from slungenv.files import atomic_write
    from slungenv.provenance import provenance

    runs = {}
    keys = set()
    for run in args.runs:
        backend, _, w = run.partition("/")
        if backend not in ("local", "ray") or not w.isdigit() or int(w) < 1:
            ap.error(f"--runs takes backend/workers pairs like ray/2, got {run!r}")
        workers = int(w)
        wall, key = suite_wall(backend, workers, args.episodes)
        keys.add(key)
        runs[f"{backend}/{workers}"] = round(wall, 2)
        print(f"{backend} x{workers}: {wall:.1f} s", file=sys.stderr)
    from slungenv.dist import run_jobs

    t0 = time.perf_counter()
    run_jobs(_noop, list(range(200)), workers=2)
    local_job_ms = 1e3 * (time.perf_counter() - t0) / 200
    over = ray_overhead(500)
    doc = {
        "command": "python docs/results/bench/dist.py " + " ".join(argv or sys.argv[1:]),
        "episodes_per_policy": args.episodes,
        "suite_wall_s": runs,
        "identical_rows": len(keys) == 1,
        "ray_vs_local_2": _ratio(runs, "ray/2", "local/2"),
        "scaling_local_1_to_2": _ratio(runs, "local/1", "local/2"),
        "scaling_ray_1_to_2": _ratio(runs, "ray/1", "ray/2"),
        "ray_task": over,
        "local_process_job_ms_incl_pool_start": local_job_ms,
        "provenance": provenance(),
    }
    atomic_write(args.out, lambda fh: fh.write(json.dumps(doc, indent=1) + "\n"))
    print(json.dumps({k: v for k, v in doc.items() if k != "provenance"}, indent=1))
    return 0 if doc["identical_rows"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
