"""``emfac experiment <name> [key=value ...]`` and ``emfac experiment --list``."""

from __future__ import annotations

import sys

from . import EXPERIMENTS, ExperimentError, _load_all, run_experiment


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("experiment", help="regenerate a figure or table of Section V")
    p.add_argument("name", nargs="?", help="experiment name (--list shows them)")
    p.add_argument("overrides", nargs="*", help="key=value, e.g. budget=smoke launcher=ray")
    p.add_argument("--list", action="store_true", help="list the experiments")
    p.set_defaults(func=cmd_experiment)


def cmd_experiment(args) -> int:
    _load_all()
    if args.list or not args.name:
        for name in sorted(EXPERIMENTS):
            doc = (EXPERIMENTS[name].__doc__ or "").strip().splitlines()[0]
            print(f"{name:20s} {doc}")
        return 0 if args.list else 2
    try:
        out = run_experiment(args.name, args.overrides)
    except ExperimentError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out}/")
    return 0
