"""Paired comparisons on the published episodes: ``python docs/results/paired.py``.

Reads the suite's ``results.json`` (``python -m slungenv evaluate --suite docs/results/suite.yml
--out docs/results``) and compares, on the same held-out episodes, each policy of
:data:`COMPARISONS` with its baseline: payload RMSE per episode (lower is better), the change of
the mean, the episodes won and lost, the two-sided Wilcoxon signed-rank test and the exact sign
test (:func:`slungenv.stats.paired_comparison`), and the crashes of both. An entry over several
training seeds is compared by its per-episode mean over the seeds (the recipe), and each seed
on its own. Writes ``paired.json`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))

from slungenv.evaluate import seed_group  # noqa: E402
from slungenv.files import atomic_write  # noqa: E402
from slungenv.stats import iqm_with_ci, paired_comparison  # noqa: E402

COMPARISONS = (
    # (task, policy entry, baseline)
    ("Waypoints", "PPO, ref. state init", "PPO"),
    ("Waypoints, mismatch", "residual SAC", "expert"),
    ("Waypoints, mismatch", "residual SAC", "adaptive expert"),
    ("Waypoints, mismatch", "adaptive expert", "expert"),
    ("Waypoints, mismatch, ekf", "residual SAC ekf-trained", "expert"),
    ("Waypoints, mismatch, ekf", "residual SAC", "expert"),
    ("Waypoints, mismatch, ekf", "residual SAC ekf-trained", "adaptive expert"),
    ("Waypoints, mismatch, ekf", "residual SAC ekf fine-tuned", "expert"),
    ("Waypoints, mismatch, ekf", "residual SAC ekf fine-tuned", "residual SAC"),
    ("Waypoints, mismatch, ekf", "residual SAC ekf fine-tuned", "adaptive expert"),
    ("Waypoints, mismatch, ekf", "adaptive expert", "expert"),
    ("Hover, ekf", "PPO ekf-trained", "PPO"),
    ("Hover, ekf", "PPO ekf-trained, lr 1e-4", "PPO"),
)


def _series(rows: list[dict], task: str, label: str, key: str) -> np.ndarray:
    got = sorted((r["seed"], r[key]) for r in rows if r["task"] == task and r["policy"] == label)
    return np.array([float(v) for _, v in got], dtype=float)


def compare(doc: dict, task: str, entry: str, base: str) -> dict:
    rows = doc["episodes"]
    labels = sorted(
        {r["policy"] for r in rows if r["task"] == task and seed_group(r["policy"]) == entry}
    )
    if not labels:
        raise ValueError(f"{task!r} has no policy {entry!r}")
    # a baseline of several training seeds: its recipe, the per-episode mean over them
    base_labels = sorted(
        {r["policy"] for r in rows if r["task"] == task and seed_group(r["policy"]) == base}
    )
    if not base_labels:
        raise ValueError(f"{task!r} has no policy {base!r}")
    b = np.mean(np.stack([_series(rows, task, lab, "payload_rmse_m") for lab in base_labels]), 0)
    per = {lab: _series(rows, task, lab, "payload_rmse_m") for lab in labels}
    recipe = np.mean(np.stack(list(per.values())), axis=0)
    out = {
        "task": task,
        "policy": entry,
        "baseline": base,
        "seeds": len(labels),
        "recipe": paired_comparison(recipe, b),
        "per_seed": {lab: paired_comparison(v, b) for lab, v in per.items()},
        # rliable's aggregate on both sides: seeds x episodes, and the baseline's episodes
        "iqm": iqm_with_ci(np.stack(list(per.values()))),
        "baseline_iqm": iqm_with_ci(
            np.stack([_series(rows, task, lab, "payload_rmse_m") for lab in base_labels])
        ),
        "crashes": {lab: int(_series(rows, task, lab, "crashed").sum()) for lab in labels},
        "baseline_crashes": int(
            sum(_series(rows, task, lab, "crashed").sum() for lab in base_labels)
        ),
    }
    return out


def table(results: list[dict]) -> str:
    lines = [
        "| task | policy | baseline | seeds | RMSE cm (baseline) | change | per seed | IQM cm "
        "(baseline) | lower/higher | Wilcoxon p | sign p | crashes (baseline) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in results:
        r = c["recipe"]
        per = " / ".join(f"{100 * p['change']:+.0f} %" for p in c["per_seed"].values())
        crashes = "+".join(str(v) for v in c["crashes"].values())
        q, qb = c["iqm"], c["baseline_iqm"]
        iq = f"{100 * q['iqm']:.2f} [{100 * q['ci'][0]:.2f}, {100 * q['ci'][1]:.2f}] ({100 * qb['iqm']:.2f})"
        lines.append(
            f"| {c['task']} | {c['policy']} | {c['baseline']} | {c['seeds']} | "
            f"{100 * r['mean']:.2f} ({100 * r['baseline_mean']:.2f}) | {100 * r['change']:+.1f} % | "
            f"{per} | {iq} | {r['lower']}/{r['higher']} | {r['wilcoxon_p']:.2g} | {r['sign_p']:.2g} | "
            f"{crashes} ({c['baseline_crashes']}) |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=HERE / "results.json")
    ap.add_argument("--out", type=Path, default=HERE / "paired.json")
    args = ap.parse_args(argv)
    doc = json.loads(args.results.read_text())
    results = [compare(doc, *c) for c in COMPARISONS]
    text = table(results)
    out = {
        "what": "paired comparisons of payload RMSE on the published held-out episodes",
        "command": "python docs/results/paired.py",
        "results_seed": doc.get("seed"),
        "episodes": doc.get("episodes_per_task"),
        "results_commit": (doc.get("provenance") or {}).get("git", {}).get("commit"),
        "comparisons": results,
        "table": text,
    }
    atomic_write(args.out, lambda fh: fh.write(json.dumps(out, indent=1) + "\n"))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
