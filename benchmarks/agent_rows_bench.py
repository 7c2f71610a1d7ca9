"""What ``trainer.agent_rows`` saves: one update with every row beside fewer drawn rows.

    .venv/bin/python -m benchmarks.agent_rows_bench [--scales 20 50] [--cases itd3 emfac
        emfac_frozen] [--fractions 0.5 0.25] [--rounds 6] [--record results/bench/agent_rows.json]
        [--write-docs]

For each scale and case, at one thread and the recipe's own precision (the scale files from
30 per side on set bfloat16): one trainer, whose TD3 loss draws ``fraction x batch_size x n``
(frame, agent) rows or takes every row, alternated update by update on the same drawn
minibatches (``benchmarks.scale_bench``'s cases), so the ratio is side by side. The rows
change only which rows run through the critic heads and enter the losses
(``emfac.losses.td3.TwinCriticTD3Loss.draw_rows``); the critic-input builder (EMFAC's
attention over the n (n - 1) pairs) and the actor still see every row, so the saving is the
heads' share of the update. ``--record`` writes the numbers with the machine; ``--write-docs``
draws the ``<!-- bench:agent_rows -->`` block of docs/performance.md from that record.
"""
from __future__ import annotations

import argparse
import logging
import statistics
import time

import torch

from .scale_bench import (
    CASES,
    ROOT,
    filled_trainer,
    keep_record,
    machine_line,
    parse_with_command,
    record_arguments,
)

RECORD = ROOT / "results" / "bench" / "agent_rows.json"


def measure(n: int, case: str, fractions, rounds: int) -> list[dict]:
    algo, extra = CASES[case]
    tr = filled_trainer(f"{algo}_{n}v{n}", extra)
    loss = tr.learner.loss.module
    every = int(tr.cfg.trainer.batch_size) * n
    settings = [None, *(max(n, round(f * every / n) * n) for f in fractions)]
    batches = tr.buffer.sample_many(len(settings) * (rounds + 2))
    times = {s: [] for s in settings}
    for r, b in enumerate(batches):
        loss.agent_rows = s = settings[r % len(settings)]
        t = time.perf_counter()
        tr.update(b)
        if r >= 2 * len(settings):  # two warm-up rounds (and both actor-step phases)
            times[s].append(time.perf_counter() - t)
    base = statistics.median(times[None])
    return [{"n": n, "case": case, "precision": str(tr.precision).removeprefix("torch."),
             "agent_rows": s, "rows_share": (s or every) / every,
             "ms": 1e3 * statistics.median(times[s]), "speedup": base / statistics.median(times[s])}
            for s in settings]


def docs_block(record: dict) -> str:
    head = (f"{machine_line(record)}; every row and the drawn rows alternated update by "
            "update on one trainer.")
    columns = ("| n | case | precision | trainer.agent_rows | share of the rows | ms / update | "
               "x every row |")
    lines = [head, "", columns, "|---|---|---|---|---|---|---|"]
    for r in record["rows"]:
        rows = "null (every row)" if r["agent_rows"] is None else str(r["agent_rows"])
        lines.append(f"| {r['n']} | {r['case']} | {r['precision']} | {rows} | "
                     f"{r['rows_share']:.2f} | {r['ms']:.0f} | {r['speedup']:.2f} |")
    return "\n".join(lines) + "\n"


def run(scales=(20, 50), cases=("itd3", "emfac", "emfac_frozen"), fractions=(0.5, 0.25),
        rounds: int = 6, record_path=None, docs: bool = False,
        command: str = "python -m benchmarks.agent_rows_bench") -> dict:
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    print("\ntrainer.agent_rows against every row, one thread, the recipe's precision")
    rows = []
    for n in scales:
        for case in cases:
            for r in measure(n, case, fractions, rounds):
                rows.append(r)
                print(f"{n:>4} {case:<13} {r['precision']:<8} rows {r['rows_share']:.2f} "
                      f"{r['ms']:8.1f} ms  {r['speedup']:.2f}x", flush=True)
    torch.set_num_threads(threads)
    return keep_record(rows, command, record_path, "agent_rows" if docs else None, docs_block)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scales", type=int, nargs="+", default=[20, 50])
    p.add_argument("--cases", nargs="+", default=["itd3", "emfac", "emfac_frozen"],
                   choices=list(CASES))
    p.add_argument("--fractions", type=float, nargs="+", default=[0.5, 0.25])
    p.add_argument("--rounds", type=int, default=6)
    record_arguments(p, RECORD)
    a, command = parse_with_command(p, argv, "benchmarks.agent_rows_bench")
    return run(a.scales, a.cases, a.fractions, a.rounds, a.record, a.write_docs, command)


if __name__ == "__main__":
    main()
