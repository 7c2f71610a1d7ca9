"""Training throughput: environment alone, collection, and gradient updates per second.

    .venv/bin/python -m benchmarks.train_bench [--scales 5 20 50] [--algos itd3 matd3]
        [--updates 40] [--threads 1] [--stock] [--json out.json]

For each scale: frames/s of the batched environment alone (random actions), of the
Collector with the exploring actor, and gradient updates/s (batch 256, hidden [128, 128],
twin critics for TD3) of each algorithm's full update (sample, critic step, delayed actor
step, soft target update). ``--stock`` adds the straightforward TorchRL pipeline
(MultiAgentMLP + unmodified TD3Loss) for comparison. Numbers depend on machine load: the
report prints the 1-minute load average next to them.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import torch

from emfac.envs import make_env
from emfac.recipes import compose
from emfac.trainer import Trainer

# the straightforward TorchRL pipeline: TorchRL's MultiAgentMLP (which takes the type as the
# observation's scalar, not as a one-hot) and TD3Loss unmodified; the recipe's other settings
STOCK_OVERRIDES = {"td3": ["algo.mlp=multiagent_mlp", "algo.type_input=scalar",
                           "algo.loss=td3_stock"],
                   "ddpg": ["algo.mlp=multiagent_mlp", "algo.type_input=scalar"]}


def stock_overrides(algo: str) -> list[str]:
    return STOCK_OVERRIDES["td3" if "td3" in algo else "ddpg"]


def env_fps(cfg, steps=100):
    env = make_env(cfg, int(cfg.env.num_envs), seed=0)
    td = env.reset()
    for _ in range(5):
        td = env.rand_action(td)
        _, td = env.step_and_maybe_reset(td)
    t = time.perf_counter()
    for _ in range(steps):
        td = env.rand_action(td)
        _, td = env.step_and_maybe_reset(td)
    return steps * int(cfg.env.num_envs) / (time.perf_counter() - t)


def collector_fps(trainer, batches=4):
    from torchrl.collectors import Collector

    fpb = int(trainer.cfg.trainer.frames_per_batch)
    c = Collector(trainer.env, trainer.explore, frames_per_batch=fpb,
                  total_frames=fpb * (batches + 1), auto_register_policy_transforms=False)
    it = iter(c)
    next(it)
    t = time.perf_counter()
    n = 0
    for b in it:
        trainer.buffer.extend(b)
        n += b.numel()
    dt = time.perf_counter() - t
    c.shutdown()
    return n / dt


def updates_per_s(trainer, updates=40, warmup=6):
    with torch.no_grad():
        td = trainer.env.rollout(64, trainer.explore, break_when_any_done=False)
    trainer.buffer.extend(td)
    for b in trainer.buffer.sample_many(warmup):
        trainer.update(b)
    t = time.perf_counter()
    done = 0
    while done < updates:
        for b in trainer.buffer.sample_many(min(16, updates - done)):
            trainer.update(b)
            done += 1
    return updates / (time.perf_counter() - t)


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--scales", type=int, nargs="+", default=[5, 20, 50])
    p.add_argument("--algos", nargs="+", default=["itd3", "matd3"])
    p.add_argument("--updates", type=int, default=40)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--stock", action="store_true")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    rows = []
    for n in a.scales:
        base = compose(f"itd3_{n}v{n}", ["trainer.progress=false"])
        rows.append({"scale": f"{n}v{n}", "what": "env alone (random actions)",
                     "frames_per_s": env_fps(base)})
        variants = [(algo, []) for algo in a.algos]
        if a.stock:
            variants += [(algo + " stock", stock_overrides(algo)) for algo in a.algos]
        for name, extra in variants:
            algo = name.split()[0]
            cfg = compose(f"{algo}_{n}v{n}", ["trainer.progress=false", *extra])
            tr = Trainer(cfg)
            if a.threads:
                torch.set_num_threads(a.threads)
            row = {"scale": f"{n}v{n}", "what": name,
                   "frames_per_s": collector_fps(tr),
                   "updates_per_s": updates_per_s(tr, a.updates)}
            rows.append(row)
        for r in rows:
            if r["scale"] == f"{n}v{n}":
                print(f"{r['scale']:>6} {r['what']:<28} frames/s {r['frames_per_s']:9.0f}"
                      + (f"   updates/s {r['updates_per_s']:7.1f}" if "updates_per_s" in r else ""),
                      flush=True)
    load = os.getloadavg()[0]
    print(f"threads={torch.get_num_threads()} load1={load:.2f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"rows": rows, "threads": torch.get_num_threads(), "load1": load}, f,
                      indent=2)
    return rows


if __name__ == "__main__":
    main()
