"""What ``trainer.live_rows`` saves: the masked update on every row beside the live rows only.

    .venv/bin/python -m benchmarks.live_rows_bench [--scales 20 50] [--cases itd3
        emfac_frozen] [--steps 120] [--rounds 6] [--record results/bench/live_rows.json]
        [--write-docs]

For each scale and case, at one thread and the recipe's own precision: one trainer with
``algo.mask_done_agents=true``, its replay filled by ``--steps`` steps of uniform random
actions in 8 games (several games each, so that the sampled frames hold defenders already
done), whose TD3 loss runs the critic heads on every row or on the rows the mask keeps,
alternated turn by turn (``policy_delay`` updates a turn, so both sides take the delayed
actor step alike). The row says what share of the rows the
heads ran on (the most live rows of any agent, over the minibatch's frames: the padding of
``TwinCriticTD3Loss.live_rows_of``) beside the share the mask keeps. Random actions end the
games by breaches more than a trained defence does, so a run's share differs.
The replay holds 4 096 frames, which is what the rollout fills. ``--write-docs`` draws the
``<!-- bench:live_rows -->`` block of docs/performance.md.
"""
from __future__ import annotations

import argparse
import logging
import statistics
import time

import torch

from emfac.recipes import compose
from emfac.replay import ACTING_KEY
from emfac.trainer import Trainer

from .scale_bench import (
    CASES,
    ROOT,
    keep_record,
    machine_line,
    parse_with_command,
    record_arguments,
)

RECORD = ROOT / "results" / "bench" / "live_rows.json"


def measure(n: int, case: str, steps: int, rounds: int) -> dict:
    algo, extra = CASES[case]
    cfg = compose(f"{algo}_{n}v{n}", ["trainer.progress=false", "trainer.num_threads=1",
                                      "env.num_envs=8", "trainer.buffer_size=4096",
                                      "algo.mask_done_agents=true",
                                      "trainer.live_rows=true", *extra])
    tr = Trainer(cfg)
    with torch.no_grad():
        tr.buffer.extend(tr.env.rollout(steps, tr.explore, break_when_any_done=False))
    loss = tr.learner.loss.module
    delay = int(tr.learner.loss.policy_delay)  # each side's turn spans both actor-step phases
    batches = iter(tr.buffer.sample_many(2 * delay * (rounds + 1)))
    times, heads, kept = {True: [], False: []}, [], []
    for r in range(rounds + 1):
        for live in (False, True):
            loss.live_rows = live
            turn = [next(batches) for _ in range(delay)]
            for b in turn:
                keep = b.get(ACTING_KEY).squeeze(-1)
                kept.append(keep.float().mean().item())
                heads.append(keep.sum(0).max().item() / keep.shape[0])
            t = time.perf_counter()
            for b in turn:
                tr.update(b)
            if r:  # the first round warms up
                times[live].append((time.perf_counter() - t) / delay)
    every, live = (1e3 * statistics.median(times[k]) for k in (False, True))
    return {"n": n, "case": case, "precision": str(tr.precision).removeprefix("torch."),
            "kept_share": statistics.mean(kept), "heads_share": statistics.mean(heads),
            "every_ms": every, "live_ms": live, "speedup": every / live}


def docs_block(record: dict) -> str:
    head = (f"{machine_line(record)}; every row and the live rows alternated on one trainer, "
            "two updates a turn (both actor-step phases).")
    columns = ("| n | case | precision | rows the mask keeps | rows the heads run | "
               "every row ms | live rows ms | speed-up |")
    lines = [head, "", columns, "|---|---|---|---|---|---|---|---|"]
    for r in record["rows"]:
        lines.append(f"| {r['n']} | {r['case']} | {r['precision']} | {r['kept_share']:.2f} | "
                     f"{r['heads_share']:.2f} | {r['every_ms']:.0f} | {r['live_ms']:.0f} | "
                     f"{r['speedup']:.2f}x |")
    return "\n".join(lines) + "\n"


def run(scales=(20, 50), cases=("itd3", "emfac_frozen"), steps: int = 120, rounds: int = 6,
        record_path=None, docs: bool = False,
        command: str = "python -m benchmarks.live_rows_bench") -> dict:
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    print("\nThe masked update on every row beside the live rows only, one thread")
    rows = []
    for n in scales:
        for case in cases:
            r = measure(n, case, steps, rounds)
            rows.append(r)
            print(f"{n:>4} {case:<13} {r['precision']:<8} mask keeps {r['kept_share']:.2f}, "
                  f"heads run {r['heads_share']:.2f}: every row {r['every_ms']:8.1f} ms, "
                  f"live rows {r['live_ms']:8.1f} ms: {r['speedup']:.2f}x", flush=True)
    torch.set_num_threads(threads)
    return keep_record(rows, command, record_path, "live_rows" if docs else None, docs_block)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scales", type=int, nargs="+", default=[20, 50])
    p.add_argument("--cases", nargs="+", default=["itd3", "emfac_frozen"])
    p.add_argument("--steps", type=int, default=120)
    p.add_argument("--rounds", type=int, default=6)
    record_arguments(p, RECORD)
    a, command = parse_with_command(p, argv, "benchmarks.live_rows_bench")
    return run(a.scales, a.cases, a.steps, a.rounds, a.record, a.write_docs, command)


if __name__ == "__main__":
    main()
