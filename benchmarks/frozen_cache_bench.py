"""What caching f_att's frozen top-k weights saves: the frozen update, cached beside scored.

    .venv/bin/python -m benchmarks.frozen_cache_bench [--scales 20 50] [--algos emfac_wo_emf
        emfac] [--rounds 6] [--record results/bench/frozen_cache.json] [--write-docs]

Once f_att is frozen its top-k weights are a fixed function of a stored observation, so the
replay stores them per frame and the critic inputs read them instead of scoring the n (n - 1)
pairs of 2 x 256 observations at every update (``algo.emfac.cache_frozen_attention``,
docs/emfac.md). For each scale and learner, at one thread and the recipe's own precision,
two trainers frozen from the start (``algo.emfac.freeze_after=0``), one with the cache and
one without, time their updates in alternation
(``benchmarks.algo_bench.interleaved_updates_per_s``). ``--write-docs`` draws the
``<!-- bench:frozen_cache -->`` block of docs/performance.md from the record.
"""
from __future__ import annotations

import argparse
import logging

import torch

from .algo_bench import interleaved_updates_per_s
from .scale_bench import (
    ROOT,
    filled_trainer,
    keep_record,
    machine_line,
    parse_with_command,
    record_arguments,
)

RECORD = ROOT / "results" / "bench" / "frozen_cache.json"


def measure(n: int, algo: str, rounds: int) -> dict:
    trainers = [filled_trainer(f"{algo}_{n}v{n}", ["algo.emfac.freeze_after=0",
                                                   f"algo.emfac.cache_frozen_attention={c}"])
                for c in ("false", "true")]
    torch.set_num_threads(1)
    scored, cached = (1e3 / u for u in interleaved_updates_per_s(trainers, rounds, 3))
    return {"n": n, "algo": algo, "precision": str(trainers[0].precision).removeprefix("torch."),
            "scored_ms": scored, "cached_ms": cached, "speedup": scored / cached}


def docs_block(record: dict) -> str:
    head = f"{machine_line(record)}; the two trainers timed in alternation."
    lines = [head, "", "| n | learner | precision | scored ms | cached ms | speed-up |",
             "|---|---|---|---|---|---|"]
    for r in record["rows"]:
        lines.append(f"| {r['n']} | {r['algo']} | {r['precision']} | {r['scored_ms']:.0f} | "
                     f"{r['cached_ms']:.0f} | {r['speedup']:.2f}x |")
    return "\n".join(lines) + "\n"


def run(scales=(20, 50), algos=("emfac_wo_emf", "emfac"), rounds: int = 6, record_path=None,
        docs: bool = False, command: str = "python -m benchmarks.frozen_cache_bench") -> dict:
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    threads = torch.get_num_threads()
    print("\nThe frozen update with f_att's top-k weights scored against cached, one thread")
    rows = []
    for n in scales:
        for algo in algos:
            r = measure(n, algo, rounds)
            rows.append(r)
            print(f"{n:>4} {algo:<14} {r['precision']:<8} scored {r['scored_ms']:8.1f} ms, "
                  f"cached {r['cached_ms']:8.1f} ms: {r['speedup']:.2f}x", flush=True)
    torch.set_num_threads(threads)
    return keep_record(rows, command, record_path, "frozen_cache" if docs else None, docs_block)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scales", type=int, nargs="+", default=[20, 50])
    p.add_argument("--algos", nargs="+", default=["emfac_wo_emf", "emfac"])
    p.add_argument("--rounds", type=int, default=6)
    record_arguments(p, RECORD)
    a, command = parse_with_command(p, argv, "benchmarks.frozen_cache_bench")
    return run(a.scales, a.algos, a.rounds, a.record, a.write_docs, command)


if __name__ == "__main__":
    main()
