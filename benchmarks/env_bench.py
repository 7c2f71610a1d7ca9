"""Environment throughput: the tensor step against the plain per-environment, per-agent loop."""

from __future__ import annotations

import time

import numpy as np
import torch
from perimeter_defense import GROUP, PerimeterDefenseEnv

from .loop_env import LoopEnv


def _tensor_rate(n, batch, steps, device="cpu"):
    env = PerimeterDefenseEnv(n, batch_size=(batch,), seed=0, device=device)
    td = env.reset()
    gen = torch.Generator(device=device).manual_seed(0)
    actions = [torch.rand(batch, n, 2, generator=gen, device=device) * 2 - 1 for _ in range(8)]
    for k in range(3):  # warm-up
        td.set((GROUP, "action"), actions[k])
        _, td = env.step_and_maybe_reset(td)
    if device != "cpu":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for k in range(steps):
        td.set((GROUP, "action"), actions[k % 8])
        _, td = env.step_and_maybe_reset(td)
    if device != "cpu":
        torch.cuda.synchronize()
    return n * batch * steps / (time.perf_counter() - start)


def _loop_rate(n, batch, budget_s=1.5, episode_steps=50):
    """The loop has no reset of its own: it restarts from a fresh tensor-env state every
    ``episode_steps`` (untimed), so that it never runs on finished (cheaper) episodes."""
    env = PerimeterDefenseEnv(n, batch_size=(batch,), seed=0)
    rng = np.random.default_rng(0)
    steps, elapsed = 0, 0.0
    while elapsed < budget_s:
        env.reset()
        loop = LoopEnv(env)
        for _ in range(episode_steps):
            action = rng.uniform(-1, 1, (batch, n, 2))
            start = time.perf_counter()
            loop.step(action)
            elapsed += time.perf_counter() - start
            steps += 1
            if elapsed > budget_s:
                break
    return n * batch * steps / elapsed


def run(scales=(10, 20, 50), batches=(1, 64, 256), steps=50, device="cpu") -> list[dict]:
    rows = []
    print(f"\nEnvironment: agent-steps per second, random actions, {torch.get_num_threads()} "
          f"torch threads, device {device}")
    print(f"{'n':>4} {'batch':>6} {'tensor step':>14} {'python loop':>14} {'ratio':>8}")
    for n in scales:
        for b in batches:
            tensor = _tensor_rate(n, b, steps, device)
            loop = _loop_rate(n, b) if device == "cpu" else float("nan")
            rows.append({"n": n, "batch": b, "tensor": tensor, "loop": loop, "ratio": tensor / loop})
            print(f"{n:>4} {b:>6} {tensor:>14,.0f} {loop:>14,.0f} {tensor / loop:>8.1f}",
                  flush=True)
    return rows
