"""Learning curves from run directories: ``python -m train.curves``.

Reads each run's ``eval/evaluations.npz`` (periodic deterministic evaluation, SB3 format) and
``summary.json`` and plots mean evaluation return (band: min to max over the evaluation
episodes) and, where the env reports it, the evaluation success rate, against env steps.
One row of panels per env id; horizontal reference lines mark a baseline's return::

    python -m train.curves --run SAC=runs/sac_hover --run PPO=runs/ppo_hover \\
        --ref expert@slungenv/Hover-v0=123.4 --out docs/results/learning_curves.png
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

_LEGEND_INSIDE = 6
"""A panel with more runs (and reference lines) than this gets its legend beside the row."""


def load_curve(run_dir: str | Path) -> dict[str, Any]:
    """``{"steps", "mean", "low", "high", "success" (or None), "wall_s"}`` of one run."""
    run = Path(run_dir)
    npz = run / "eval" / "evaluations.npz"
    if not npz.is_file():
        raise FileNotFoundError(f"no evaluations in {run} (expected {npz})")
    with np.load(npz) as d:
        res = np.asarray(d["results"], dtype=float)
        steps = np.asarray(d["timesteps"], dtype=int)
        succ = np.asarray(d["successes"], dtype=float).mean(axis=1) if "successes" in d else None
    wall = None
    summary = run / "summary.json"
    if summary.is_file():
        wall = json.loads(summary.read_text()).get("wall_s")
    return {
        "steps": steps,
        "mean": res.mean(axis=1),
        "low": res.min(axis=1),
        "high": res.max(axis=1),
        "success": succ,
        "wall_s": wall,
    }


def _parse_pairs(items: Sequence[str], what: str) -> dict[str, str]:
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"{what} must look like LABEL=VALUE, got {item!r}")
        k, _, v = item.partition("=")
        out[k.strip()] = v.strip()
    return out


def plot_curves(
    runs: Mapping[str, str | Path],
    out: str | Path,
    refs: Mapping[str, float] | None = None,
    title: str | None = None,
) -> Path:
    """Plot the runs' curves: one row per env id (from each run's ``config.yml``), columns
    evaluation return and (if any run logs it) evaluation success rate.

    ``refs`` maps ``"LABEL@ENV_ID"`` (or plain ``LABEL`` for every row) to a return drawn as a
    horizontal line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import yaml

    curves = {label: load_curve(d) for label, d in runs.items()}
    env_of: dict[str, str] = {}
    for label, d in runs.items():
        cfg = Path(d) / "config.yml"
        env_of[label] = (
            (yaml.safe_load(cfg.read_text()) or {}).get("env_id", "?") if cfg.is_file() else "?"
        )
    envs = list(dict.fromkeys(env_of.values()))
    has_succ = any(c["success"] is not None for c in curves.values())
    ncol = 2 if has_succ else 1
    fig, axes = plt.subplots(len(envs), ncol, figsize=(5.5 * ncol, 3.6 * len(envs)), squeeze=False)
    for r, env in enumerate(envs):
        ax = axes[r, 0]
        mine = [label for label in curves if env_of[label] == env]
        # one color per run of the panel (tab10's ten repeat beyond ten runs)
        cmap = plt.get_cmap("tab10" if len(mine) <= 10 else "tab20")
        for label, c in curves.items():
            if env_of[label] != env:
                continue
            color = cmap(mine.index(label) % cmap.N)
            wall = f" ({c['wall_s'] / 60:.0f} min)" if c["wall_s"] else ""
            ax.plot(c["steps"], c["mean"], color=color, label=f"{label}{wall}")
            ax.fill_between(c["steps"], c["low"], c["high"], color=color, alpha=0.15, lw=0)
            if has_succ and c["success"] is not None:
                axes[r, 1].plot(c["steps"], 100 * c["success"], color=color, label=label)
        j = 0
        for key, value in (refs or {}).items():
            label, _, where = key.partition("@")
            if where and where != env:
                continue
            ax.axhline(float(value), color="k", ls=("--", ":", "-.")[j % 3], lw=1, label=label)
            j += 1
        ax.set_title(env, fontsize=10)
        ax.set_xlabel("env steps")
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
        if len(ax.get_legend_handles_labels()[0]) <= _LEGEND_INSIDE:
            ax.legend(fontsize=8)
        else:  # beside the row's last panel: inside, it would cover the curves
            h, lab = ax.get_legend_handles_labels()
            axes[r, -1].legend(h, lab, fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
        if has_succ:
            axes[r, 1].set_title(env, fontsize=10)
            axes[r, 1].set_xlabel("env steps")
            axes[r, 1].set_ylabel("evaluation success [%]")
            axes[r, 1].set_ylim(-5, 105)
            axes[r, 1].grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")  # (the legends beside the panels)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m train.curves",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--run", action="append", required=True, metavar="LABEL=DIR")
    p.add_argument(
        "--ref",
        action="append",
        default=[],
        metavar="LABEL[@ENV_ID]=RETURN",
        help="horizontal reference line (e.g. the expert's return)",
    )
    p.add_argument("--title")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    refs = {k: float(v) for k, v in _parse_pairs(args.ref, "--ref").items()}
    path = plot_curves(_parse_pairs(args.run, "--run"), args.out, refs, args.title)
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
