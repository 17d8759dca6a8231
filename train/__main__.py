"""``python -m train``: train PPO / SAC / TD3 (optionally residual) on a slungenv env.

Examples::

    python -m train --algo sac --env slungenv/Hover-v0 --env-kwargs obs_mode=state \\
        --timesteps 60000 --seed 0 --out runs/sac_hover
    python -m train --algo sac --env slungenv/Waypoints-v0 --residual --timesteps 30000 \\
        --out runs/rsac_waypoints
    python -m train --resume --out runs/sac_hover --timesteps 90000   # continue to 90k steps
    python -m train sweep --config train/sweeps/tiny.yml --out runs/sweep_tiny   # seeds x grid

``python -m train sweep`` runs a grid of seeds x hyperparameter overrides, one run per folder,
with a summary across seeds (``python -m train sweep --help``, :mod:`train.sweep`).

Hyperparameters come from ``train/hyperparams/<algo>.yml`` (entry keyed by env id, see
:mod:`train.config`); ``--hyperparams key=value`` overrides any entry key (dotted keys nest,
values are YAML: ``policy_kwargs.net_arch=[64,64]``).
"""

from __future__ import annotations

import argparse
import sys

from train.config import ALGOS, VEC_ENVS, build_config, parse_overrides
from train.trainer import read_config, train


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--algo", choices=ALGOS, help="algorithm (required unless --resume)")
    p.add_argument("--env", dest="env_id", help="Gymnasium env id (required unless --resume)")
    p.add_argument(
        "--residual",
        action="store_true",
        help="learn a correction to the expert (action_mode=residual)",
    )
    p.add_argument(
        "--env-kwargs",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="arguments of gym.make, e.g. obs_mode=state randomize=true",
    )
    p.add_argument(
        "--hyperparams",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="override YAML entry keys, e.g. learning_rate=1e-3 n_envs=1",
    )
    p.add_argument("--hyperparams-file", help="YAML file instead of train/hyperparams/<algo>.yml")
    p.add_argument("--timesteps", type=int, help="total env steps (default: the entry's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="run directory, e.g. runs/sac_hover")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint (its config.yml "
        "is used; only --timesteps, --threads and --no-progress apply)",
    )
    p.add_argument("--n-envs", type=int, help="parallel envs (default: the entry's)")
    p.add_argument(
        "--vec-env",
        choices=VEC_ENVS,
        help="native: slungenv's vector env, its worlds over up to one process per CPU "
        "(default); subproc: SB3's SubprocVecEnv; dummy: SB3's DummyVecEnv (same episodes)",
    )
    p.add_argument("--eval-freq", type=int, help="env steps between evaluations (0: none)")
    p.add_argument("--eval-episodes", type=int, help="episodes per evaluation")
    p.add_argument("--checkpoint-freq", type=int, help="env steps between checkpoints")
    p.add_argument(
        "--init-from",
        metavar="MODEL.zip",
        help="start from this model's weights and observation statistics (fine-tuning, e.g. "
        "on another reward) instead of a fresh policy",
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["sweep"]:
        from train.sweep import main as sweep_main

        return sweep_main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        if args.resume:
            cfg = read_config(args.out)
            if args.timesteps is not None:
                cfg.timesteps = args.timesteps
            cfg.threads = args.threads
            cfg.progress_bar = not args.no_progress
            cfg.__post_init__()
        else:
            if args.algo is None or args.env_id is None:
                raise ValueError("--algo and --env are required for a new run")
            cfg = build_config(
                args.algo,
                args.env_id,
                args.out,
                timesteps=args.timesteps,
                seed=args.seed,
                residual=args.residual,
                env_kwargs=parse_overrides(args.env_kwargs),
                hyperparams=parse_overrides(args.hyperparams),
                hyperparams_file=args.hyperparams_file,
                n_envs=args.n_envs,
                vec_env=args.vec_env,
                eval_freq=args.eval_freq,
                eval_episodes=args.eval_episodes,
                checkpoint_freq=args.checkpoint_freq,
                init_from=args.init_from,
                threads=args.threads,
                device=args.device,
                progress_bar=not args.no_progress,
            )
        summary = train(cfg, resume=args.resume)
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"python -m train: error: {exc}", file=sys.stderr)
        return 2
    best = summary["best_eval"]
    print(
        f"trained {summary['timesteps']} steps in {summary['wall_s']:.0f} s "
        f"({summary['steps_per_s']} steps/s)"
        + (f"; best eval return {best['mean_return']:.2f} at step {best['step']}" if best else "")
        + f" -> {cfg.out}"
    )
    return 1 if summary["interrupted"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
