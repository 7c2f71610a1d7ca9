"""``emfac experiment <name> [key=value ...]`` and ``emfac experiment --list``."""

from __future__ import annotations

import os
import signal
import sys

from . import ExperimentError, list_experiments, run_experiment


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("experiment", help="regenerate a figure or table of Section V")
    p.add_argument("name", nargs="?", help="experiment name (--list shows them)")
    p.add_argument("overrides", nargs="*", help="key=value, e.g. budget=smoke launcher=ray")
    p.add_argument("--list", action="store_true", help="list the experiments")
    p.set_defaults(func=cmd_experiment)


def cmd_experiment(args) -> int:
    from .runner import RunsInterrupted

    if args.list or not args.name:
        for name, doc in list_experiments():
            print(f"{name:20s} {doc}")
        return 0 if args.list else 2
    signalled = []

    def on_signal(signum, frame):
        signalled.append(signum)
        if len(signalled) > 1:  # a second Ctrl-C: at once, whatever was running
            print("aborted; the finished training runs are kept in the job store",
                  file=sys.stderr, flush=True)
            os._exit(130)
        raise KeyboardInterrupt

    # SIGTERM as Ctrl-C; a stop inside torch code can surface as another error, so whether
    # a signal came is recorded here rather than read off the exception
    old = signal.signal(signal.SIGTERM, on_signal)
    old_int = signal.signal(signal.SIGINT, on_signal)
    try:
        out = run_experiment(args.name, args.overrides)
    except ExperimentError as e:
        print(f"emfac: error: {e}", file=sys.stderr)
        return 2
    except RunsInterrupted as e:
        print(f"interrupted: {e}; run the same command again to go on", file=sys.stderr)
        return 130
    except BaseException:
        if not signalled:
            raise
        print("interrupted; the finished training runs are kept in the job store: run the "
              "same command again to go on", file=sys.stderr)
        return 130
    finally:
        # once stopped the process is ending: a further Ctrl-C would only land in a finalizer
        signal.signal(signal.SIGTERM, signal.SIG_IGN if signalled else old)
        signal.signal(signal.SIGINT, signal.SIG_IGN if signalled else old_int)
    print(f"wrote {out}/")
    return 0
