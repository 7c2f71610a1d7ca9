"""The learning ladder: each rung a recipe, trained at a fixed budget of gradient updates and
compared with the untrained actor and the rule-based defence on the same evaluation games.

    .venv/bin/python -m benchmarks.ladder [--algo itd3] [--rungs 1v1_velocity 1v1_rate ...]
        [--updates 4000] [--seeds 0] [--out reports/ladder] [key=value ...]

The rungs, easiest first (docs/learning.md): ``1v1_velocity`` (one velocity type, no wind),
``1v1_rate`` (one rate type, no wind), ``1v1`` (all 16 types, wind), ``2v2``, ``5v5``,
``10v10``. A failing rung says where learning breaks: the dynamics, the type mix, or the
number of agents. The budget is counted in updates (``--updates`` per rung, or
``rung=updates`` pairs in ``--budget``), so another machine reproduces the table; the wall
time is printed beside it. Runs land in ``--out``/runs and are reused when already finished.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

RUNGS = ("1v1_velocity", "1v1_rate", "1v1", "2v2", "5v5", "10v10")


def frames_for(cfg, updates: int) -> int:
    """Frames that give ``updates`` gradient updates after the warm-up, whole batches."""
    t = cfg.trainer
    batches = math.ceil(updates / int(t.updates_per_batch))
    warm = math.ceil(max(int(t.learning_starts), int(t.batch_size)) / int(t.frames_per_batch))
    return (batches + warm) * int(t.frames_per_batch)


def train_rung(algo: str, rung: str, updates: int, seed: int, out: Path, overrides=()):
    """Train ``<algo>_<rung>`` (or reuse a finished run) and return its summary."""
    from emfac.recipes import compose
    from emfac.trainer import start_run

    run_dir = out / "runs" / f"{algo}_{rung}" / f"s{seed}-u{updates}"
    if (run_dir / "summary.json").exists():
        return json.loads((run_dir / "summary.json").read_text())
    cfg = compose(f"{algo}_{rung}", [f"seed={seed}", f"run.root={out / 'runs'}",
                                      f"run.id=s{seed}-u{updates}", "trainer.progress=false",
                                      *overrides])
    cfg.trainer.total_frames = frames_for(cfg, updates)
    cfg.eval.every_frames = max(cfg.trainer.total_frames // 4, 1)
    return start_run(cfg).train()


def reference(algo: str, rung: str, which: str, overrides=()) -> dict:
    """The untrained actor (``algo``'s, seed 0), the rule-based defence or the privileged
    planner (the top line) on the same games."""
    from emfac.evaluate import evaluate
    from emfac.recipes import compose
    from emfac.trainer import Trainer

    name = f"{which}_{rung}" if which in ("rule_based", "planner") else f"{algo}_{rung}"
    cfg = compose(name, ["trainer.progress=false", *overrides])
    return evaluate(Trainer(cfg).actor, cfg)


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(prog="python -m benchmarks.ladder", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", default="itd3")
    p.add_argument("--rungs", nargs="+", default=list(RUNGS))
    p.add_argument("--updates", type=int, default=4000, help="gradient updates per rung")
    p.add_argument("--budget", nargs="*", default=[], metavar="RUNG=UPDATES",
                   help="per-rung update budgets overriding --updates")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--out", default="reports/ladder")
    p.add_argument("overrides", nargs="*", help="key=value for every run")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    budget = {r: args.updates for r in args.rungs}
    budget.update({k: int(v) for k, v in (b.split("=") for b in args.budget)})
    out = Path(args.out)
    rows = []
    for rung in args.rungs:
        t0 = time.perf_counter()
        runs = [train_rung(args.algo, rung, budget[rung], s, out, args.overrides)
                for s in args.seeds]
        succ = torch.tensor([r["success_rate"] for r in runs], dtype=torch.float64)
        coll = torch.tensor([r["collision_rate"] for r in runs], dtype=torch.float64)
        untrained = reference(args.algo, rung, "untrained", args.overrides)
        rule = reference(args.algo, rung, "rule_based", args.overrides)
        planner = reference(args.algo, rung, "planner", args.overrides)
        rows.append({
            "rung": rung, "updates": budget[rung], "frames": runs[0]["frames"],
            "seeds": len(runs), "success": succ.mean().item(),
            "success_spread": succ.std(unbiased=False).item(), "collisions": coll.mean().item(),
            "untrained": untrained["success_rate"], "rule_based": rule["success_rate"],
            "rule_based_collisions": rule["collision_rate"],
            "planner": planner["success_rate"], "wall_s": time.perf_counter() - t0,
        })
        print(_line(rows[-1]), flush=True)
    table = markdown(rows, args.algo)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.algo}.md").write_text(table)
    print("\n" + table)
    return rows


def _line(r: dict) -> str:
    return (f"{r['rung']:>13s}: {r['success']:.3f} +- {r['success_spread']:.3f} "
            f"(untrained {r['untrained']:.3f}, rule-based {r['rule_based']:.3f}, "
            f"planner {r['planner']:.3f}) "
            f"after {r['updates']} updates, {r['frames']} frames, {r['wall_s']:.0f} s")


def markdown(rows: list[dict], algo: str) -> str:
    head = ("| rung | updates | frames | seeds | success | collisions | planner | untrained | "
            "rule-based | rule-based collisions | wall s |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")
    body = "".join(
        f"| {r['rung']} | {r['updates']} | {r['frames']} | {r['seeds']} | "
        f"{r['success']:.3f} +- {r['success_spread']:.3f} | {r['collisions']:.4f} | "
        f"{r['planner']:.3f} | {r['untrained']:.3f} | {r['rule_based']:.3f} | "
        f"{r['rule_based_collisions']:.4f} | {r['wall_s']:.0f} |\n" for r in rows)
    return f"# Learning ladder: {algo}\n\n" + head + body


if __name__ == "__main__":
    main()
