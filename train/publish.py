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

The copied ``config.yml`` keeps the run's ``meta.seeds`` (:mod:`slungenv.protocol`): the reset
seeds it was trained and selected on. ``--selection LO:HI`` (repeatable) adds a range of
episodes on which this model was chosen by hand (checkpoints or settings compared), so that no
published figure is measured there. A run written before the ranges were recorded gets those
its config implies (training envs, evaluation env, and its ``init_from`` checkpoint's).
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


def _seeds(cfg: dict[str, Any], selection: list[Any]) -> dict[str, Any]:
    from slungenv.protocol import checkpoint_seeds, merge, run_seeds

    meta = cfg.get("meta") or {}
    if meta.get("seeds") is not None:
        rec = {k: [list(r) for r in v] for k, v in checkpoint_seeds(cfg).items()}
    else:
        parent = None
        init = cfg.get("init_from")
        if init and (Path(init).parent / "config.yml").is_file():
            pdoc = yaml.safe_load((Path(init).parent / "config.yml").read_text()) or {}
            parent = checkpoint_seeds(pdoc)
        rec = run_seeds(
            int(cfg.get("seed", 0)),
            int(cfg.get("n_envs", 1)),
            bool(cfg.get("eval_freq", 1)),
            parent=parent,
        )
    rec["selection"] = [list(r) for r in merge([*rec["selection"], *selection])]
    return rec


def publish(
    run: str | Path, dest: str | Path, which: str = "best", selection: list[Any] | None = None
) -> dict[str, Any]:
    """Write the checkpoint directory ``dest`` from run directory ``run`` (module docstring);
    ``selection``: extra ``[lo, hi)`` seed ranges this model was chosen on."""
    from baselines.sb3 import algo_class, vecnormalize_path
    from slungenv.protocol import seed_range

    sel = [seed_range(r, "selection") for r in (selection or [])]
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
    cfg.setdefault("meta", {})["seeds"] = _seeds(cfg, sel)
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
    p.add_argument(
        "--selection",
        action="append",
        default=[],
        metavar="LO:HI",
        help="seeds LO..HI-1 on which this model was chosen by hand (repeatable); recorded "
        "in meta.seeds so no published figure is measured on them",
    )
    args = p.parse_args(argv)
    from slungenv.protocol import seed_range

    try:
        sel = [seed_range(r, "--selection") for r in args.selection]
    except ValueError as exc:
        p.error(str(exc))
    info = publish(args.run, args.dest, args.which, sel)
    print(json.dumps(info))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
