"""Copy a trained run into a small, self-contained checkpoint: ``python -m train.publish``.

::

    python -m train.publish runs/sac_hover baselines/checkpoints/sac_hover [--which best]

The destination gets ``model.zip`` (the run's best-by-evaluation model, its final one or its
last checkpoint) with its
``model_vecnormalize.pkl``, the run's ``config.yml`` (plus a ``published`` note saying which
model and step it is), ``summary.json`` and ``eval/evaluations.npz`` (the learning curve).
The optimiser states are reset before saving: they are only needed to continue training
(``--resume`` uses the run directory, not this copy) and would double the size. The result
loads with :class:`baselines.sb3.SB3Policy` or the algorithm's own ``load``.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

import yaml


def _fresh_optimizers(model: Any) -> None:
    """Replace every optimiser by a new one of the same class and hyperparameters (no state)."""
    pol = model.policy
    for owner in (pol, getattr(pol, "actor", None), getattr(pol, "critic", None)):
        opt = getattr(owner, "optimizer", None)
        if opt is None:
            continue
        groups = [{k: v for k, v in g.items() if k != "params"} for g in opt.param_groups]
        params = [g["params"] for g in opt.param_groups]
        owner.optimizer = type(opt)(
            [{"params": p, **g} for p, g in zip(params, groups, strict=True)]
        )
    ent = getattr(model, "ent_coef_optimizer", None)
    if ent is not None:
        model.ent_coef_optimizer = type(ent)(
            ent.param_groups[0]["params"], lr=ent.param_groups[0]["lr"]
        )


def publish(run: str | Path, dest: str | Path, which: str = "best") -> dict[str, Any]:
    """Write the checkpoint directory ``dest`` from run directory ``run`` (module docstring)."""
    from baselines.sb3 import algo_class, vecnormalize_path

    run, dest = Path(run), Path(dest)
    files = {
        "best": run / "best_model.zip",
        "final": run / "model.zip",
        "last": run / "checkpoints" / "last.zip",
    }
    if which not in files:
        raise ValueError(f"which must be one of {sorted(files)}, got {which!r}")
    src = files[which]
    if not src.is_file():
        raise FileNotFoundError(f"no {src.name} in {run}")
    cfg = yaml.safe_load((run / "config.yml").read_text())
    model = algo_class(cfg["algo"]).load(str(src), device="cpu")
    _fresh_optimizers(model)
    dest.mkdir(parents=True, exist_ok=True)
    model.save(str(dest / "model.zip"))
    stats = vecnormalize_path(src)  # last.zip -> last_vecnormalize.pkl, as the trainer names it
    if stats.is_file():
        shutil.copyfile(stats, dest / "model_vecnormalize.pkl")
    summary = (
        json.loads((run / "summary.json").read_text()) if (run / "summary.json").is_file() else {}
    )
    note = {
        "from_run": str(run),
        "model": src.name,
        "step": int(model.num_timesteps),
        "best_eval": summary.get("best_eval"),
    }
    cfg["published"] = note
    cfg["out"] = str(dest)
    (dest / "config.yml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    if summary:
        (dest / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    npz = run / "eval" / "evaluations.npz"
    if npz.is_file():
        (dest / "eval").mkdir(exist_ok=True)
        shutil.copyfile(npz, dest / "eval" / "evaluations.npz")
    size = sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())
    return {**note, "dest": str(dest), "bytes": size}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m train.publish",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run")
    p.add_argument("dest")
    p.add_argument(
        "--which",
        choices=("best", "final", "last"),
        default="best",
        help="best by evaluation, the final model, or the last checkpoint (a run "
        "stopped early has no final model)",
    )
    args = p.parse_args(argv)
    info = publish(args.run, args.dest, args.which)
    print(json.dumps(info))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
