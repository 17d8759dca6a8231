"""How far the published table's floats move when the CPU's float kernels change.

A published float is not bitwise-reproducible across CPUs: numpy's SIMD loops, OpenBLAS, MKL
(torch's matmuls) and torch's vectorised ops pick kernels by the CPU's instruction set, and the
closed loop amplifies last-bit differences. This script reruns the first ``--episodes`` episodes
of every (task, policy) of the published suite under kernel settings that emulate other CPUs
(each in its own process) and compares every column with the committed ``results.csv``.
``tests/test_evaluate.py`` takes its tolerances from the result, ``reproducibility.json``.

    python docs/results/reproducibility.py --episodes 3 --out docs/results/reproducibility.json

The file records the largest absolute and relative deviation of each column from the published
rows, per setting and over all of them, for each kind of policy (a float32 network from a
checkpoint, or the float64 experts), and every discrete outcome (success, crash, length) that
changed. "native" compares this machine with the one that published the table.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
SUITE = HERE / "suite.yml"
PUBLISHED = HERE / "results.csv"

_NO_AVX512 = "X86_V4 AVX512_ICL AVX512_SPR"
# Each setting runs the suite as a CPU with that instruction set would choose its kernels.
SETTINGS: dict[str, dict[str, str]] = {
    "native": {},
    "numpy without AVX-512": {"NPY_DISABLE_CPU_FEATURES": _NO_AVX512},
    "OpenBLAS Haswell kernels": {"OPENBLAS_CORETYPE": "Haswell"},
    "torch AVX2 (ATen + MKL)": {"ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "AVX2"},
    "AVX2 machine (all of the above)": {
        "NPY_DISABLE_CPU_FEATURES": _NO_AVX512,
        "OPENBLAS_CORETYPE": "Haswell",
        "ATEN_CPU_CAPABILITY": "avx2",
        "MKL_CBWR": "AVX2",
    },
    "SSE4.2 machine": {
        "NPY_DISABLE_CPU_FEATURES": "X86_V3 " + _NO_AVX512,
        "OPENBLAS_CORETYPE": "Nehalem",
        "ATEN_CPU_CAPABILITY": "default",
        "MKL_CBWR": "SSE4_2",
    },
}
REPORTED = [
    {"row": "Hover/PPO/0", "column": "return", "rerun": 4.26485, "published": 4.26891},
]
CONTINUOUS = (
    "return",
    "payload_rmse_m",
    "payload_max_err_m",
    "max_swing_deg",
    "final_err_m",
    "completion_time_s",
    "max_tilt_deg",
    "saturation_fraction",
    "slack_fraction",
)
DISCRETE = ("seed", "success", "crashed", "crash_reason", "length")

# Tolerances of the published-table test (tests/test_evaluate.py) on continuous columns, as a
# relative bound |rerun - published| <= rtol |published|: MARGIN times the largest deviation
# measured for that (task, policy) and column ("by_policy"), and never below the floor of its
# kind. Floors: the analytic controllers moved by at most 1.2e-6 (the CSV's 6-digit rounding),
# so 1e-4; the networks by 9.5e-4 on the machine of the issue-14 report (REPORTED), so 1e-2.
# completion_time_s (the first time the 5 cm hold is reached: a threshold event) gets one 50 Hz
# period of slack or the row's relative tolerance, whichever is larger. Discrete outcomes (EXACT)
# stay exact, except the (row, column) pairs a setting did change ("discrete_changes"; only a
# diverging network may be among them, tests/test_evaluate.py).
MARGIN = 5.0
FLOOR_RTOL = {"analytic": 1e-4, "network": 1e-2}
COMPLETION_ATOL_S = 0.02
EXACT = ("seed", "success", "crashed", "crash_reason", "length")
# Continuous columns whose presence is itself an outcome: the completion time is empty when the
# hold is never reached, so a setting can turn it from empty to a time (a "discrete change" of
# that column, allowed for a network like those of EXACT).
THRESHOLD = ("completion_time_s",)


def rtol(measured: dict[str, dict[str, object]], row: str, column: str) -> float:
    """Relative tolerance of ``column`` for ``row`` = "task/policy" (see :data:`MARGIN`)."""
    m = measured[row]
    return max(FLOOR_RTOL[str(m["kind"])], MARGIN * float(m.get(column, 0.0)))


def within(rerun: str, published: str, column: str, rel: float) -> bool:
    """Whether a rerun's CSV cell matches the published one within the tolerance."""
    x, y = _float(rerun), _float(published)
    if x is None or y is None:
        return x is None and y is None
    if column == "completion_time_s":
        return abs(x - y) <= max(COMPLETION_ATOL_S, rel * abs(y)) + 1e-9
    return abs(x - y) <= rel * abs(y)


_CHILD = """
import sys
from slungenv.evaluate import run_suite
run_suite(sys.argv[1], sys.argv[2], episodes=int(sys.argv[3]), progress=False)
"""


def policy_kinds(suite: Path = SUITE) -> dict[tuple[str, str], str]:
    """``{(task, policy): "network" or "analytic"}``: a checkpoint runs a float32 network (torch
    kernels), the experts and the baseline are float64 numpy/MuJoCo code."""
    import yaml

    from slungenv.evaluate import suite_policy

    doc = yaml.safe_load(suite.read_text(encoding="utf-8"))
    kinds = {}
    for task, t in doc["tasks"].items():
        for entry, given in t["policies"].items():
            for label, spec, _ in suite_policy(task, entry, given):  # one per training seed
                kinds[(task, label)] = "network" if (ROOT / spec).is_dir() else "analytic"
    return kinds


def read_rows(path: Path, episodes: int) -> dict[tuple[str, str, str], dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return {
            (r["task"], r["policy"], r["episode"]): r
            for r in csv.DictReader(fh)
            if int(r["episode"]) < episodes
        }


def _float(text: str) -> float | None:
    return float(text) if text not in ("", "nan", "None") else None


def compare(
    rerun: dict[tuple[str, str, str], dict[str, str]],
    published: dict[tuple[str, str, str], dict[str, str]],
) -> dict[str, object]:
    """Largest deviation of each continuous column and every changed discrete outcome."""
    if set(rerun) != set(published):
        raise ValueError(f"rows differ: {sorted(set(rerun) ^ set(published))}")
    kinds = policy_kinds()
    cols: dict[str, dict[str, dict[str, object]]] = {}
    by_policy: dict[str, dict[str, float]] = {}
    changed: list[dict[str, str]] = []
    for key in sorted(rerun):
        a, b = rerun[key], published[key]
        for col in DISCRETE:
            if a[col] != b[col]:
                changed.append(
                    {"row": "/".join(key), "column": col, "rerun": a[col], "published": b[col]}
                )
        for col in CONTINUOUS:
            x, y = _float(a[col]), _float(b[col])
            if (x is None) != (y is None):
                changed.append(
                    {"row": "/".join(key), "column": col, "rerun": a[col], "published": b[col]}
                )
                continue
            if x is None or y is None:
                continue
            d = abs(x - y)
            r = d / abs(y) if y != 0 else (0.0 if d == 0 else math.inf)
            pol = by_policy.setdefault("/".join(key[:2]), {})
            pol[col] = max(pol.get(col, 0.0), r)
            kind = cols.setdefault(kinds[key[:2]], {})
            c = kind.setdefault(col, {"max_abs": 0.0, "max_rel": 0.0, "worst_row": None})
            if r > c["max_rel"]:
                c.update(max_rel=r, worst_row="/".join(key))
            c["max_abs"] = max(c["max_abs"], d)
    return {"columns": cols, "by_policy": by_policy, "discrete_changes": changed}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=3, help="first episodes per policy (>= 1)")
    ap.add_argument("--out", type=Path, default=HERE / "reproducibility.json")
    ap.add_argument("--jobs", type=int, default=2, help="settings run at once")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.jobs < 1:
        ap.error("--episodes and --jobs must be >= 1")
    published = read_rows(PUBLISHED, args.episodes)
    from slungenv.provenance import provenance

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        pending = list(SETTINGS.items())
        running: list[tuple[str, subprocess.Popen, Path]] = []
        done: dict[str, dict[str, object]] = {}
        while pending or running:
            while pending and len(running) < args.jobs:
                name, env = pending.pop(0)
                out = Path(tmp) / str(len(done) + len(running))
                proc = subprocess.Popen(
                    [sys.executable, "-c", _CHILD, str(SUITE), str(out), str(args.episodes)],
                    cwd=ROOT,
                    env={**os.environ, **env},
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                    text=True,
                )
                running.append((name, proc, out))
            name, proc, out = running.pop(0)
            _, err = proc.communicate()
            if proc.returncode != 0:
                raise RuntimeError(f"setting {name!r} failed:\n{err}")
            done[name] = {
                "env": SETTINGS[name],
                **compare(read_rows(out / "results.csv", args.episodes), published),
            }
            print(
                f"[{len(done)}/{len(SETTINGS)}] {name}: {time.perf_counter() - t0:.0f} s",
                file=sys.stderr,
            )
    # Largest deviation over every setting, per policy kind and column.
    overall: dict[str, dict[str, dict[str, object]]] = {}
    for res in done.values():
        for kind, kcols in res["columns"].items():
            for col, c in kcols.items():
                o = overall.setdefault(kind, {}).setdefault(
                    col, {"max_abs": 0.0, "max_rel": 0.0, "worst": None}
                )
                if c["max_rel"] > o["max_rel"]:
                    o.update(max_rel=c["max_rel"], worst=c["worst_row"])
                o["max_abs"] = max(o["max_abs"], c["max_abs"])
    # Largest relative deviation per (task, policy) and column, over settings and episodes.
    by_policy: dict[str, dict[str, object]] = {}
    kinds = policy_kinds()
    for res in done.values():
        for row, pcols in res.pop("by_policy").items():
            task, label = row.split("/", 1)
            b = by_policy.setdefault(row, {"kind": kinds[(task, label)]})
            for col, r in pcols.items():
                b[col] = max(b.get(col, 0.0), r)
    doc = {
        "what": "deviation of the suite's first episodes from the published results.csv under CPU-kernel settings",
        "command": f"python docs/results/reproducibility.py --episodes {args.episodes}",
        "episodes_per_policy": args.episodes,
        "rows": len(published),
        "wall_s": round(time.perf_counter() - t0, 1),
        "overall": overall,
        "by_policy": by_policy,
        # Seen on another machine by the report that asked for tolerances (issue 14), at c3b9edc.
        "reported_elsewhere": REPORTED,
        "discrete_changes": sorted(
            {(c["row"], c["column"]) for r in done.values() for c in r["discrete_changes"]}
        ),
        # (task/policy, column) pairs that changed in some setting: not held exact by the test
        "inexact": sorted(
            {
                (c["row"].rsplit("/", 1)[0], c["column"])
                for r in done.values()
                for c in r["discrete_changes"]
            }
        ),
        "settings": done,
        "provenance": provenance(),
    }
    from slungenv.files import atomic_write

    atomic_write(args.out, lambda fh: fh.write(json.dumps(doc, indent=1) + "\n"))
    print(json.dumps(overall, indent=1))
    print(f"discrete changes: {doc['discrete_changes']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
