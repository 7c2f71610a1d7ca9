"""``emfac`` console script: train, eval, recipes.

    emfac train <recipe> [key=value ...]
    emfac train --resume <run-dir> [key=value ...]
    emfac eval <run-dir> [key=value ...]       (e.g. eval.episodes=100)
    emfac recipes
    emfac summary <run-dir> ...               (mean and spread over seeds)
    emfac experiment <name> [key=value ...]   (Section V figures and tables into reports/)
    emfac export <run-dir> [--format onnx|torchscript] [--out DIR]   (one file per defender)
    emfac replay <run-dir> [--episode K] [--out replay.html]      (an interactive 3D page)
    emfac clean [--all] [--jobs DIR]          (free the experiments' job store)

Bad input (unknown recipe or key, malformed scale, non-positive budgets) prints one line
``emfac: error: ...`` and exits with code 2 before anything is written; a recipe is checked
before torch is imported, so that takes well under a second. Ctrl-C (SIGINT), SIGTERM or SIGHUP
during ``train`` checkpoints after the update in progress and exits 130.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from emfac.recipes import RecipeError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="emfac", description=__doc__.split("\n")[0])
    p.add_argument("-v", "--verbose", action="store_true",
                   help="keep torchrl's INFO lines and warnings")
    # -v after the subcommand too; SUPPRESS keeps it from resetting the one given before
    verbose = argparse.ArgumentParser(add_help=False)
    verbose.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                         help="keep torchrl's INFO lines and warnings")
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train a recipe (or resume a run)", parents=[verbose])
    t.add_argument("recipe", nargs="?", help="<algo>_<n>v<n>, see `emfac recipes`")
    # default=[]: without it argparse names an empty key=value list as a missing argument
    t.add_argument("overrides", nargs="*", default=[], help="key=value")
    t.add_argument("--resume", metavar="RUN_DIR", help="resume a run from its last checkpoint")
    t.add_argument("--json", action="store_true",
                   help="print summary.json at the end instead of the short summary")
    e = sub.add_parser("eval", help="evaluate a run's last checkpoint", parents=[verbose])
    e.add_argument("run_dir")
    e.add_argument("overrides", nargs="*", default=[],
                   help="key=value (eval.episodes=100, ...)")
    r = sub.add_parser("recipes", help="list every recipe, or show one's configuration")
    r.add_argument("--show", metavar="RECIPE",
                   help="print RECIPE's resolved configuration, one key per line, marking "
                        "the keys that paper=true sets and the paper's value")
    r.add_argument("overrides", nargs="*", default=[], help="key=value (with --show)")
    m = sub.add_parser("summary", help="mean and spread of summary.json over run dirs")
    m.add_argument("run_dirs", nargs="+")
    m.add_argument("--eval", action="store_true", help="read eval_summary.json instead")
    c = sub.add_parser("clean", help="free the disk the experiments' job store takes")
    c.add_argument("--jobs", default=str(Path("reports") / "jobs"),
                   help="the job store (default reports/jobs)")
    c.add_argument("--all", action="store_true",
                   help="also the finished results, so every experiment trains again")
    c.add_argument("--dry-run", action="store_true", help="say what would go, remove nothing")
    from emfac.experiments.cli import add_parser as add_experiment_parser

    add_experiment_parser(sub)
    from emfac.deploy_cli import add_parsers as add_deploy_parsers

    add_deploy_parsers(sub)
    return p


def cmd_train(args) -> int:
    from emfac.recipes import compose, load_run_config

    # the recipe and the keys first: a typo is reported before torch is imported (seconds)
    if args.resume:
        overrides = ([args.recipe] if args.recipe else []) + list(args.overrides)
        load_run_config(Path(args.resume), overrides)
    else:
        if not args.recipe:
            raise RecipeError("train: give a recipe (see `emfac recipes`) or --resume RUN_DIR")
        cfg = compose(args.recipe, args.overrides)

    from emfac.progress import summary_text
    from emfac.signals import Interrupted, stop_on_signals
    from emfac.trainer import resume_run, start_run

    trainer = resume_run(Path(args.resume), overrides) if args.resume else start_run(cfg)
    if not args.resume:
        print(f"run dir: {trainer.run_dir}", file=sys.stderr)
    def abort():
        print(f"aborted at {trainer.frames} frames, without a checkpoint; resume from the "
              f"last one with: emfac train --resume {trainer.run_dir}", file=sys.stderr)
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(130)

    try:
        with stop_on_signals(trainer, abort=abort, ignore_after_stop=True):
            summary = trainer.train(resume=bool(args.resume))
    except Interrupted as e:
        print(f"interrupted at {e.frames} frames; resume with: emfac train --resume "
              f"{e.run_dir}", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(summary_text(summary, trainer.reference_eval()))
    return 0


def cmd_eval(args) -> int:
    from emfac.recipes import load_run_config

    run_dir = Path(args.run_dir)
    cfg = load_run_config(run_dir, args.overrides)
    ckpt_dir = run_dir / "checkpoints"
    if not any((ckpt_dir / n).exists() for n in ("last.pt", "prev.pt")):
        raise RecipeError(f"{run_dir}: no checkpoints/last.pt to evaluate")
    from emfac.errors import CheckpointMismatch
    from emfac.evaluate import evaluate
    from emfac.run_files import atomic_write, read_checkpoint
    from emfac.trainer import Trainer

    sd, ckpt = read_checkpoint(ckpt_dir, doing="evaluating")
    trainer = Trainer(cfg, run_dir)
    try:
        trainer.actor.load_state_dict(sd["actor"])
    except RuntimeError as e:
        raise CheckpointMismatch(f"checkpoint {ckpt} does not fit the networks of "
                                 f"{cfg.recipe!r}: {str(e).splitlines()[0]}") from e
    ev = evaluate(trainer.actor, cfg)
    summary = {"recipe": cfg.recipe, "seed": int(cfg.seed), **ev, "checkpoint": str(ckpt),
               "frames": int(sd["frames"])}
    atomic_write(run_dir / "eval_summary.json", json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


def cmd_recipes(args) -> int:
    from emfac.recipes import list_recipes, show_recipe

    if args.show:
        print(show_recipe(args.show, args.overrides))
    elif args.overrides:
        raise RecipeError("recipes: overrides go with --show RECIPE")
    else:
        print("\n".join(list_recipes()))
    return 0


def cmd_summary(args) -> int:
    import statistics

    name = "eval_summary.json" if args.eval else "summary.json"
    rows = []
    for d in args.run_dirs:
        path = Path(d) / name
        if not path.exists():  # a run still training, or interrupted: the others still count
            print(f"emfac: note: skipping {d}: no {name}", file=sys.stderr)
            continue
        rows.append(json.loads(path.read_text()))
    if not rows:
        raise RecipeError(f"no {name} in any of the {len(args.run_dirs)} run dirs")
    keys = ["success_rate", "collision_rate", "test_reward", "frames", "updates", "wall_time_s"]
    out = {"runs": len(rows), "recipes": sorted({r["recipe"] for r in rows})}
    for k in keys:
        vals = [float(r[k]) for r in rows if k in r]
        if vals:
            out[k] = {"mean": statistics.fmean(vals),
                      "std": statistics.pstdev(vals) if len(vals) > 1 else 0.0,
                      "min": min(vals), "max": max(vals)}
    print(json.dumps(out, indent=2))
    return 0


def cmd_clean(args) -> int:
    from emfac.experiments.job_store import clean_store

    return clean_store(Path(args.jobs), everything=args.all, dry_run=args.dry_run)


def _quiet_third_party() -> None:
    """torchrl's coloured INFO lines and its init_random_frames warning say nothing a user
    can act on; set before torchrl is imported (child processes inherit them)."""
    os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("RL_WARNINGS", "False")
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # if torchrl is already imported
    # passed on to multiprocessing's resource tracker when it starts: after the os._exit of a
    # second Ctrl-C it frees the replay buffer's semaphores, and says so in a warning
    sys.warnoptions.append("ignore::UserWarning:multiprocessing.resource_tracker")


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if not getattr(args, "verbose", False):
        _quiet_third_party()
    try:
        commands = {"train": cmd_train, "eval": cmd_eval, "recipes": cmd_recipes,
                    "summary": cmd_summary, "clean": cmd_clean,
                    "experiment": lambda a: a.func(a),
                    "export": lambda a: a.func(a), "replay": lambda a: a.func(a)}
        return commands[args.command](args)
    except RecipeError as e:
        print(f"emfac: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
