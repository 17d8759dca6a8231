"""How fast and how well the adaptive expert identifies the payload mass and the cable length.

Flies ``--flights`` seeded flights per task of vehicles drawn from the mismatch ranges
(``evaluate --mismatch``: payload mass x[0.5, 1.5], cable length x[0.8, 1.2]; the controller and
the estimator are told the nominal vehicle) with ``fly(controller="adaptive", plant=...)`` and
records, per flight, the identification errors at 2 s and over the rest of the flight, the time
to converge (5 % / 1 cm, to the end), the normalised squared errors and the tracking, and the
nominal expert on the same vehicle for comparison.

    python docs/results/identification.py --obs ekf --flights 20 --seed 80000 \\
        --out docs/results/identification_ekf.json

Seeds: flight ``i`` of a task uses ``seed + i`` for both the draw and the flight; the published
runs use seeds nobody tuned on (the identifier's settings were chosen on seeds 500-923 and the
env seeds 31000-31049; ekf: 90000, image: 92000).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from slungenv.evaluate import MISMATCH_RANGES
from slungenv.files import atomic_write
from slungenv.flight import fly
from slungenv.params import DEFAULT_PARAMS
from slungenv.provenance import provenance


def one_flight(task: str, seed: int, obs: str) -> dict:
    rng = np.random.default_rng(seed)
    fm = float(rng.uniform(*MISMATCH_RANGES["payload_mass"]))
    fl = float(rng.uniform(*MISMATCH_RANGES["cable_length"]))
    p = DEFAULT_PARAMS
    plant = {"m_L": p.m_L * fm, "cable_length": p.l * fl}
    ad = fly(task, "adaptive", seed=seed, state_source=obs, plant=plant, progress=False)
    nom = fly(task, "payload", seed=seed, state_source=obs, plant=plant, progress=False)
    log, m = ad.log, ad.metrics
    t = log["t"]
    after = t >= 2.0 - 1e-9
    m_err = (log["m_L_est"] - plant["m_L"]) / plant["m_L"]
    l_err = log["l_est"] - plant["cable_length"]
    k2 = int(np.argmax(after)) if after.any() else len(t) - 1
    return {
        "task": task,
        "seed": seed,
        "mass_factor": fm,
        "length_factor": fl,
        "mass_err_pct_at_2s": 100 * float(m_err[k2]),
        "length_err_mm_at_2s": 1000 * float(l_err[k2]),
        "mass_err_pct_max_after_2s": 100 * float(np.abs(m_err[after]).max())
        if after.any()
        else None,
        "length_err_mm_max_after_2s": 1000 * float(np.abs(l_err[after]).max())
        if after.any()
        else None,
        "mass_converged_s": m["est_mass_converged_s"],
        "length_converged_s": m["est_length_converged_s"],
        "mass_nees_at_2s": float(m_err[k2] ** 2 * plant["m_L"] ** 2 / log["m_L_sigma"][k2] ** 2),
        "length_nees_at_2s": float(l_err[k2] ** 2 / log["l_sigma"][k2] ** 2),
        "adaptive": {k: m[k] for k in ("success", "crashed", "payload_rmse_m")},
        "nominal": {k: nom.metrics[k] for k in ("success", "crashed", "payload_rmse_m")},
    }


def summarise(rows: list[dict]) -> dict:
    def frac(pred) -> float:
        return float(np.mean([bool(pred(r)) for r in rows]))

    def med(key: str) -> float:
        return float(np.median([r[key] for r in rows]))

    return {
        "flights": len(rows),
        "mass_within_5pct_from_2s": frac(
            lambda r: (
                r["mass_err_pct_max_after_2s"] is not None and r["mass_err_pct_max_after_2s"] <= 5
            )
        ),
        "length_within_1cm_from_2s": frac(
            lambda r: (
                r["length_err_mm_max_after_2s"] is not None
                and r["length_err_mm_max_after_2s"] <= 10
            )
        ),
        "mass_err_pct_at_2s_rms": float(
            np.sqrt(np.mean([r["mass_err_pct_at_2s"] ** 2 for r in rows]))
        ),
        "length_err_mm_at_2s_rms": float(
            np.sqrt(np.mean([r["length_err_mm_at_2s"] ** 2 for r in rows]))
        ),
        "mass_converged_s_median": med("mass_converged_s")
        if all(r["mass_converged_s"] is not None for r in rows)
        else None,
        "length_converged_s_median": med("length_converged_s")
        if all(r["length_converged_s"] is not None for r in rows)
        else None,
        "mass_nees_mean": float(np.mean([r["mass_nees_at_2s"] for r in rows])),
        "length_nees_mean": float(np.mean([r["length_nees_at_2s"] for r in rows])),
        "adaptive_success": frac(lambda r: r["adaptive"]["success"]),
        "nominal_success": frac(lambda r: r["nominal"]["success"]),
        "adaptive_crashes": frac(lambda r: r["adaptive"]["crashed"]),
        "adaptive_rmse_cm_median": 100
        * float(np.median([r["adaptive"]["payload_rmse_m"] for r in rows])),
        "nominal_rmse_cm_median": 100
        * float(np.median([r["nominal"]["payload_rmse_m"] for r in rows])),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--obs", default="ekf", choices=("truth", "ekf", "image"))
    ap.add_argument("--tasks", nargs="+", default=["swing", "waypoints"])
    ap.add_argument("--flights", type=int, default=20)
    ap.add_argument("--seed", type=int, default=80000)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.flights < 1:
        ap.error(f"--flights must be >= 1, got {args.flights}")
    if args.out.exists() and args.out.is_dir():
        ap.error(f"--out {args.out} is a folder")
    rows: list[dict] = []
    total = len(args.tasks) * args.flights
    t0 = time.time()
    for task in args.tasks:
        for i in range(args.flights):
            rows.append(one_flight(task, args.seed + i, args.obs))
            print(
                f"\r{len(rows)}/{total} flights, {time.time() - t0:.0f} s", end="", file=sys.stderr
            )
    print(file=sys.stderr)
    doc = {
        "command": " ".join(["python docs/results/identification.py", *(argv or sys.argv[1:])]),
        "obs": args.obs,
        "seed": args.seed,
        "summary": {task: summarise([r for r in rows if r["task"] == task]) for task in args.tasks},
        "flights": rows,
        "provenance": provenance(),
    }
    text = json.dumps(
        doc, indent=1, default=lambda v: None if isinstance(v, float) and math.isnan(v) else v
    )
    atomic_write(args.out, lambda fh: fh.write(text + "\n"))
    print(json.dumps(doc["summary"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
