"""Command line: ``python -m slungenv {info,demo,fly,bench,evaluate}``.

Each subcommand lives with the code it drives; this file only wires argparse to them.
"""

from __future__ import annotations

import argparse
import sys


def _cmd_info(args: argparse.Namespace) -> int:
    from slungenv.provenance import lock_status, provenance

    prov = provenance()
    lock = lock_status()
    if args.check_lock:
        # Only the lock verdict: `make venv` runs this after installing from the lock.
        if lock["matches"] is None:
            print("slungenv info: no requirements/lock.txt beside the package", file=sys.stderr)
            return 1
        for name, (want, have) in sorted(lock["differ"].items()):
            print(f"  {name}: locked {want}, installed {have or 'nothing'}", file=sys.stderr)
        print(f"installed packages {'match' if lock['matches'] else 'DIFFER FROM'} {lock['lock']}")
        return 0 if lock["matches"] else 1

    from slungenv.params import SystemParams

    print("slungenv provenance (recorded in every results file)")
    for k, v in prov["versions"].items():
        print(f"  {k:18s} {v or 'not installed'}")
    print(f"  {'cpu':18s} {prov['cpu']} ({' '.join(prov['cpu_features']) or 'no flags read'})")
    print(f"  {'platform':18s} {prov['platform']}")
    git = prov["git"]
    if git["commit"] is None:
        print(f"  {'commit':18s} unknown (not a git checkout)")
    else:
        print(f"  {'commit':18s} {git['commit']}{' (dirty tree)' if git['dirty'] else ''}")
    if lock["matches"] is None:
        print(f"  {'lock':18s} none found (an installed package, not a source checkout)")
    elif lock["matches"]:
        print(f"  {'lock':18s} installed set matches {lock['lock']}")
    else:
        print(f"  {'lock':18s} installed set DIFFERS from {lock['lock']}:")
        for name, (want, have) in sorted(lock["differ"].items()):
            print(f"    {name}: locked {want}, installed {have or 'nothing'}")
    p = SystemParams()
    print("default parameters")
    for k, v in p.to_dict().items():
        print(f"  {k:18s} {v}")
    print(f"  thrust/weight      {p.thrust_to_weight:.3f}")
    print(f"  swing frequency    {p.swing_frequency:.3f} rad/s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="slungenv", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p_info = sub.add_parser(
        "info", help="print versions, CPU, commit, the lock check and the default parameters"
    )
    p_info.add_argument(
        "--check-lock",
        action="store_true",
        help="only say whether the installed packages match requirements/lock.txt (exit 1 if not)",
    )
    p_info.set_defaults(func=_cmd_info)
    # Subcommands registered by the modules that implement them.
    for modname in ("slungenv.flight_io", "slungenv.bench", "slungenv.evaluate"):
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
