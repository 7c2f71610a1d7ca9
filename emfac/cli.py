"""``emfac`` console script: train, eval, recipes.

    emfac train <recipe> [key=value ...]
    emfac train --resume <run-dir> [key=value ...]
    emfac eval <run-dir> [key=value ...]       (e.g. eval.episodes=100)
    emfac recipes
    emfac summary <run-dir> ...               (mean and spread over seeds)
    emfac experiment <name> [key=value ...]   (Section V figures and tables into reports/)

Bad input (unknown recipe or key, malformed scale, non-positive budgets) prints one line
``emfac: error: ...`` and exits with code 2 before anything is written.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from emfac.recipes import RecipeError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="emfac", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train a recipe (or resume a run)")
    t.add_argument("recipe", nargs="?", help="<algo>_<n>v<n>, see `emfac recipes`")
    t.add_argument("overrides", nargs="*", help="key=value")
    t.add_argument("--resume", metavar="RUN_DIR", help="resume a run from its last checkpoint")
    e = sub.add_parser("eval", help="evaluate a run's last checkpoint")
    e.add_argument("run_dir")
    e.add_argument("overrides", nargs="*", help="key=value (eval.episodes=100, ...)")
    sub.add_parser("recipes", help="list every recipe")
    m = sub.add_parser("summary", help="mean and spread of summary.json over run dirs")
    m.add_argument("run_dirs", nargs="+")
    m.add_argument("--eval", action="store_true", help="read eval_summary.json instead")
    from emfac.experiments.cli import add_parser as add_experiment_parser

    add_experiment_parser(sub)
    return p


def cmd_train(args) -> int:
    from emfac.recipes import compose
    from emfac.trainer import resume_run, start_run

    if args.resume:
        overrides = ([args.recipe] if args.recipe else []) + list(args.overrides)
        trainer = resume_run(Path(args.resume), overrides)
        summary = trainer.train(resume=True)
    else:
        if not args.recipe:
            raise RecipeError("train: give a recipe (see `emfac recipes`) or --resume RUN_DIR")
        cfg = compose(args.recipe, args.overrides)
        trainer = start_run(cfg)
        print(f"run dir: {trainer.run_dir}", file=sys.stderr)
        summary = trainer.train()
    print(json.dumps(summary, indent=2))
    return 0


def cmd_eval(args) -> int:
    from emfac.evaluate import evaluate
    from emfac.recipes import load_run_config
    from emfac.trainer import Trainer, atomic_write

    run_dir = Path(args.run_dir)
    cfg = load_run_config(run_dir, args.overrides)
    ckpt = run_dir / "checkpoints" / "last.pt"
    if not ckpt.exists():
        raise RecipeError(f"{run_dir}: no checkpoints/last.pt to evaluate")
    trainer = Trainer(cfg, run_dir)
    import torch

    trainer.actor.load_state_dict(torch.load(ckpt, weights_only=True)["actor"])
    ev = evaluate(trainer.actor, cfg)
    summary = {"recipe": cfg.recipe, "seed": int(cfg.seed), **ev, "checkpoint": str(ckpt),
               "frames": int(torch.load(ckpt, weights_only=True)["frames"])}
    atomic_write(run_dir / "eval_summary.json", json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


def cmd_recipes(args) -> int:
    from emfac.recipes import list_recipes

    print("\n".join(list_recipes()))
    return 0


def cmd_summary(args) -> int:
    import statistics

    name = "eval_summary.json" if args.eval else "summary.json"
    rows = []
    for d in args.run_dirs:
        path = Path(d) / name
        if not path.exists():
            raise RecipeError(f"{d}: no {name}")
        rows.append(json.loads(path.read_text()))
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


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        commands = {"train": cmd_train, "eval": cmd_eval, "recipes": cmd_recipes,
                    "summary": cmd_summary, "experiment": lambda a: a.func(a)}
        return commands[args.command](args)
    except RecipeError as e:
        print(f"emfac: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
