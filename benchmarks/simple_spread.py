"""A learning curve on MPE simple_spread: ``maddpg_simple_spread`` (or another
``<algo>_simple_spread``) trained at a modest budget, beside the random policy on the same
evaluation episodes.

    .venv/bin/python -m benchmarks.simple_spread [--recipe maddpg_simple_spread]
        [--frames 200000] [--seeds 0] [--out reports/simple_spread]
        [--figure docs/figures/maddpg_simple_spread.png] [--extra LABEL=RUN_DIR ...]
        [key=value ...]

Prints the evaluation return at each evaluation (the mean over agents of the 25-step
episode return, ``eval.episodes`` episodes), frames, updates and wall time, and the random
policy's and the untrained actor's return on the same episodes, and draws the curves
(``--extra``: finished runs drawn beside, e.g. another setting). Finished runs in
``--out``/runs are reused.
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from .pendulum import random_return


def train(recipe: str, seed: int, frames: int, out: Path, overrides=()) -> Path:
    """Train ``recipe`` (or reuse a finished run); its run directory."""
    from emfac.recipes import compose
    from emfac.trainer import start_run

    run_id = f"s{seed}-f{frames}"
    run_dir = out / "runs" / recipe / run_id
    if not (run_dir / "summary.json").exists():
        cfg = compose(recipe, [f"seed={seed}", f"trainer.total_frames={frames}",
                               f"run.root={out / 'runs'}", f"run.id={run_id}",
                               "trainer.progress=false", *overrides])
        start_run(cfg).train()
    return run_dir


def curve(run_dir: Path) -> list[tuple[int, int, float, float]]:
    """(frames, updates, wall time, evaluation return) at each evaluation of a run."""
    with open(run_dir / "metrics.csv", newline="") as f:
        return [(int(r["frames"]), int(r["updates"]), float(r["wall_time"]),
                 float(r["eval_test_reward"])) for r in csv.DictReader(f)
                if r["eval_test_reward"]]


def untrained_return(recipe: str, overrides=()) -> dict:
    """``recipe``'s actor before any update (seed 0) on the same evaluation episodes."""
    from emfac.evaluate import evaluate
    from emfac.recipes import compose
    from emfac.trainer import Trainer

    cfg = compose(recipe, ["trainer.progress=false", *overrides])
    return evaluate(Trainer(cfg).actor, cfg)


def plot(curves: dict, references: dict, path: Path) -> None:
    """``curves``: label -> [(frames, updates, wall, return)]; ``references``: label ->
    return of a policy that does not learn (dashed lines)."""
    from matplotlib.ticker import FuncFormatter

    from emfac.experiments.report import pyplot, save_png

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.6, 3.6))
    for label, pts in curves.items():
        ax.plot([p[0] for p in pts], [p[3] for p in pts], marker="o", markersize=3,
                label=label)
    for (label, value), style in zip(references.items(), ("--", ":")):
        ax.axhline(value, color="0.4", linestyle=style, linewidth=1, label=label)
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:.0f}k"))
    ax.set_xlabel("environment steps (frames)")
    ax.set_ylabel("evaluation return (mean over agents)")
    ax.set_title("MPE simple_spread (3 agents, 25 steps)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_png(fig, path)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(prog="python -m benchmarks.simple_spread", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", default="maddpg_simple_spread")
    p.add_argument("--frames", type=int, default=200000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--out", default="reports/simple_spread")
    p.add_argument("--figure", default="docs/figures/maddpg_simple_spread.png")
    p.add_argument("--extra", nargs="*", default=[], metavar="LABEL=RUN_DIR",
                   help="finished runs to draw beside")
    p.add_argument("overrides", nargs="*", help="key=value for every run")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    out = Path(args.out)
    curves = {}
    for seed in args.seeds:
        run_dir = train(args.recipe, seed, args.frames, out, args.overrides)
        curves[f"{args.recipe}, seed {seed}"] = pts = curve(run_dir)
        s = json.loads((run_dir / "summary.json").read_text())
        for frames, updates, wall, ret in pts:
            print(f"seed {seed}: {frames:>7d} frames, {updates:>6d} updates, {wall:6.0f} s: "
                  f"evaluation return {ret:.2f}")
        print(f"seed {seed}: final {s['test_reward']:.2f} +- {s['test_reward_std']:.2f} over "
              f"{s['episodes']} episodes, {s['frames']} frames, {s['updates']} updates, "
              f"{s['wall_time_s']:.0f} s", flush=True)
    for extra in args.extra:
        label, run_dir = extra.rsplit("=", 1)
        curves[label] = curve(Path(run_dir))
    rnd = random_return(args.recipe, args.overrides)
    still = untrained_return(args.recipe, args.overrides)
    print(f"random policy, same evaluation: {rnd['test_reward']:.2f} "
          f"+- {rnd['test_reward_std']:.2f}; untrained actor (seed 0): "
          f"{still['test_reward']:.2f} +- {still['test_reward_std']:.2f}")
    plot(curves, {"random policy": rnd["test_reward"],
                  "untrained actor": still["test_reward"]}, Path(args.figure))
    result = {"recipe": args.recipe, "curves": curves, "random_policy": rnd["test_reward"],
              "untrained_actor": still["test_reward"]}
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.recipe}.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
