"""The trainer against a published result: ``itd3_pendulum`` (TD3 on gymnasium's Pendulum-v1)
for 20 000 environment steps on several seeds, beside the random policy on the same
evaluation episodes.

    .venv/bin/python -m benchmarks.pendulum [--seeds 0 1 2] [--frames 20000]
        [--target -200] [--out reports/pendulum] [key=value ...]

rl-baselines3-zoo's TD3 reports -196 +- 119 at 20 000 steps on Pendulum-v1; the check passes
when the mean over seeds of the final evaluation return is at least ``--target``. Runs land
in ``--out``/runs and are reused when already finished, so the seeds can be trained one per
call (``--seeds 0``, then ``--seeds 1``, ...) and summarised with all of them at the end.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

RECIPE = "itd3_pendulum"


def train_seed(seed: int, frames: int, out: Path, overrides=()) -> dict:
    """Train ``itd3_pendulum`` with ``seed`` for ``frames`` steps (or reuse a finished run)."""
    from emfac.recipes import compose
    from emfac.trainer import start_run

    run_id = f"s{seed}-f{frames}"
    run_dir = out / "runs" / RECIPE / run_id
    if (run_dir / "summary.json").exists():
        return json.loads((run_dir / "summary.json").read_text())
    cfg = compose(RECIPE, [f"seed={seed}", f"trainer.total_frames={frames}",
                           f"run.root={out / 'runs'}", f"run.id={run_id}",
                           "trainer.progress=false", *overrides])
    return start_run(cfg).train()


def random_return(recipe: str = RECIPE, overrides=()) -> dict:
    """The uniform random policy on ``recipe``'s evaluation episodes (its evaluation)."""
    import torch
    from torchrl.envs.utils import RandomPolicy

    from emfac.envs import make_env
    from emfac.evaluate import evaluate
    from emfac.recipes import compose

    cfg = compose(recipe, list(overrides))
    env = make_env(cfg, min(int(cfg.eval.episodes), int(cfg.eval.num_envs)), int(cfg.eval.seed))
    torch.manual_seed(0)
    return evaluate(RandomPolicy(env.full_action_spec), cfg, env=env)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(prog="python -m benchmarks.pendulum", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--frames", type=int, default=20000, help="environment steps per seed")
    p.add_argument("--target", type=float, default=-200.0,
                   help="the mean final evaluation return that passes")
    p.add_argument("--out", default="reports/pendulum")
    p.add_argument("overrides", nargs="*", help="key=value for every run")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    out = Path(args.out)
    runs = []
    for seed in args.seeds:
        t0 = time.perf_counter()
        s = train_seed(seed, args.frames, out, args.overrides)
        runs.append(s)
        print(f"seed {seed}: final evaluation return {s['test_reward']:.1f} "
              f"(+- {s['test_reward_std']:.1f} over {s['episodes']} episodes), "
              f"{s['frames']} frames, {s['updates']} updates, {s['wall_time_s']:.0f} s "
              f"of training ({time.perf_counter() - t0:.0f} s this call)", flush=True)
    returns = [r["test_reward"] for r in runs]
    rnd = random_return(RECIPE, args.overrides)
    result = {
        "recipe": RECIPE, "seeds": args.seeds, "frames": args.frames, "returns": returns,
        "mean": statistics.fmean(returns),
        "std": statistics.pstdev(returns) if len(returns) > 1 else 0.0,
        "min": min(returns), "max": max(returns),
        "updates": [r["updates"] for r in runs], "wall_time_s": [r["wall_time_s"] for r in runs],
        "random_policy": rnd["test_reward"], "target": args.target,
    }
    result["passed"] = result["mean"] >= args.target
    print(f"{RECIPE}: {result['mean']:.1f} +- {result['std']:.1f} over {len(returns)} seeds "
          f"(min {result['min']:.1f}, max {result['max']:.1f}) at {args.frames} steps; "
          f"random policy {rnd['test_reward']:.1f}; target {args.target:.0f}: "
          f"{'PASS' if result['passed'] else 'FAIL'}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "pendulum.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
