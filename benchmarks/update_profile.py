"""Where one gradient update's time goes, by operator, at one thread: the matrix products
against the rest, and the products' own rate against the core's matmul peak.

    .venv/bin/python -m benchmarks.update_profile [--recipe itd3_50v50]
        [--precision float32 bfloat16] [--record results/bench/update_profile.json]

For each precision: ``torch.profiler`` over 4 updates (after 4 warm-up updates) on replay
samples of a seeded rollout, the self time of each operator, the share of the matrix products
(``mm``, ``addmm``, ``bmm``, ``baddbmm``) and their GFLOP/s (the update's FLOPs, counted as in
``benchmarks.scale_bench``, over the products' time), beside the peak of
``benchmarks.scale_bench.matmul_peak``.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils.flop_counter import FlopCounterMode

from .scale_bench import DTYPES, filled_trainer, machine, matmul_peak

MATMULS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def profile_update(recipe: str, dtype: torch.dtype, extra=(), updates: int = 4) -> dict:
    tr = filled_trainer(recipe, list(extra))
    tr.precision = dtype
    batches = tr.buffer.sample_many(2 * updates)
    for b in batches[:updates]:
        tr.update(b)
    with FlopCounterMode(display=False) as counter:
        tr.update(batches[0])
        tr.update(batches[1])
    flops = counter.get_total_flops() / 2
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for b in batches[updates:]:
            tr.update(b)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)  # microseconds
    matmul = sum(e.self_cpu_time_total for e in events if e.key in MATMULS)
    top = sorted(events, key=lambda e: -e.self_cpu_time_total)[:10]
    return {"recipe": recipe, "precision": str(dtype).removeprefix("torch."),
            "ms_per_update": total / updates / 1e3, "gflop": flops / 1e9,
            "matmul_share": matmul / total,
            "matmul_gflops": flops * updates / (matmul / 1e6) / 1e9,
            "top": [[e.key, e.self_cpu_time_total / total] for e in top]}


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recipe", default="itd3_50v50")
    p.add_argument("--precision", nargs="+", default=["float32", "bfloat16"],
                   choices=list(DTYPES))
    p.add_argument("--record", type=Path, default=None)
    argv = sys.argv[1:] if argv is None else list(argv)
    a = p.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    torch.set_num_threads(1)
    rows = []
    for name in a.precision:
        peak = matmul_peak(DTYPES[name])
        r = {**profile_update(a.recipe, DTYPES[name]), "peak_gflops": peak}
        rows.append(r)
        print(f"{a.recipe} {name}: {r['ms_per_update']:.0f} ms per update, matmuls "
              f"{r['matmul_share']:.0%} of it at {r['matmul_gflops']:.0f} GFLOP/s "
              f"({r['matmul_gflops'] / peak:.2f} of the {peak:.0f} peak); the rest: "
              + ", ".join(f"{k} {s:.0%}" for k, s in r["top"] if k not in MATMULS)[:300],
              flush=True)
    if a.record:
        from emfac.run_files import atomic_write

        a.record.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(a.record, json.dumps(
            {"command": " ".join(["python -m benchmarks.update_profile", *argv]),
             "load_average": os.getloadavg()[0], "rows": rows,
             "machine": machine()}, indent=1) + "\n")
    return rows


if __name__ == "__main__":
    main()
