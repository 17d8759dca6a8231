"""Command line: ``python -m slungenv {info,demo,fly,bench,evaluate}``.

Each subcommand lives with the code it drives; this file only wires argparse to them.
"""

from __future__ import annotations

import argparse
import sys


def _cmd_info(args: argparse.Namespace) -> int:
    import mujoco
    import numpy as np

    from slungenv.params import SystemParams

    p = SystemParams()
    print(f"slungenv on MuJoCo {mujoco.__version__}, numpy {np.__version__}")
    for k, v in p.to_dict().items():
        print(f"  {k:18s} {v}")
    print(f"  thrust/weight      {p.thrust_to_weight:.3f}")
    print(f"  swing frequency    {p.swing_frequency:.3f} rad/s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="slungenv", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p_info = sub.add_parser("info", help="print the default parameters")
    p_info.set_defaults(func=_cmd_info)
    # Subcommands registered by the modules that implement them.
    for modname in ("slungenv.flight", "slungenv.bench", "slungenv.evaluate"):
        try:
            mod = __import__(modname, fromlist=["add_cli"])
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
            continue
        mod.add_cli(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"slungenv {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
