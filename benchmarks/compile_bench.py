"""What ``trainer.compile`` buys: the update with its two losses compiled, beside eager.

    .venv/bin/python -m benchmarks.compile_bench [--cases itd3:5:float32 emfac:20:bfloat16
        emfac_frozen:50:bfloat16] [--rounds 6] [--mode default]
        [--record results/bench/compile.json] [--write-docs]

For each case (learner, defenders per side, precision), at one thread: a filled trainer and a
second one built with ``trainer.compile=<mode>`` on the first one's weights. The compiled
trainer's first update compiles (its time is the ``compile s`` column); then both run
``Trainer.update`` on the same replay samples, in alternation, ``per_round`` updates a side
per round, and the row gives the median of the rounds. ``--write-docs`` draws the
``<!-- bench:compile -->`` block of docs/performance.md from the record.
"""
from __future__ import annotations

import argparse
import logging
import statistics
import time

import torch

from emfac.trainer import Trainer

from .scale_bench import (
    CASES,
    ROOT,
    filled_trainer,
    keep_record,
    machine_line,
    parse_with_command,
    record_arguments,
)

RECORD = ROOT / "results" / "bench" / "compile.json"
DEFAULT_CASES = ("itd3:5:float32", "itd3:50:bfloat16", "emfac:20:bfloat16",
                 "emfac_frozen:50:bfloat16")


def parse_case(text: str) -> tuple[str, int, str]:
    case, n, precision = text.split(":")
    if case not in CASES:
        raise SystemExit(f"unknown case {case!r}; known: {', '.join(CASES)}")
    return case, int(n), precision


def measure(case: str, n: int, precision: str, mode: str, rounds: int,
            per_round: int = 3) -> dict:
    algo, extra = CASES[case]
    extra = [*extra, f"trainer.precision={precision}"]
    eager = filled_trainer(f"{algo}_{n}v{n}", extra)
    cfg = eager.cfg.copy()
    cfg.trainer.compile = mode
    compiled = Trainer(cfg)
    compiled.learner.load_state_dict(eager.learner.state_dict())
    torch.set_num_threads(1)
    batches = eager.buffer.sample_many(2 + 2 * rounds * per_round)
    t = time.perf_counter()
    compiled.update(batches[0].clone())
    compiled.update(batches[1].clone())  # the delayed actor step's graph
    compile_s = time.perf_counter() - t
    for b in batches[:2]:
        eager.update(b.clone())
    times = {"eager": [], "compiled": []}
    rest = iter(batches[2:])
    for _ in range(rounds):
        for side, tr in (("eager", eager), ("compiled", compiled)):
            chunk = [next(rest).clone() for _ in range(per_round)]
            t = time.perf_counter()
            for b in chunk:
                tr.update(b)
            times[side].append((time.perf_counter() - t) / per_round * 1e3)
    ms = {side: statistics.median(v) for side, v in times.items()}
    return {"case": case, "n": n, "precision": str(eager.precision).removeprefix("torch."),
            "mode": mode, "eager_ms": ms["eager"], "compiled_ms": ms["compiled"],
            "speedup": ms["eager"] / ms["compiled"], "compile_s": compile_s}


def docs_block(record: dict) -> str:
    head = (f"{machine_line(record)}; the eager and the compiled update timed in alternation "
            "on the same replay samples (the median of the rounds).")
    columns = "| n | case | precision | mode | eager ms | compiled ms | speed-up | compile s |"
    lines = [head, "", columns, "|---|---|---|---|---|---|---|---|"]
    for r in record["rows"]:
        lines.append(f"| {r['n']} | {r['case']} | {r['precision']} | {r['mode']} | "
                     f"{r['eager_ms']:.0f} | {r['compiled_ms']:.0f} | {r['speedup']:.2f}x | "
                     f"{r['compile_s']:.0f} |")
    return "\n".join(lines) + "\n"


def run(cases=DEFAULT_CASES, mode: str = "default", rounds: int = 6, record_path=None,
        docs: bool = False, command: str = "python -m benchmarks.compile_bench") -> dict:
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    threads = torch.get_num_threads()
    print(f"\nThe update with its losses compiled (trainer.compile={mode}) beside eager, "
          "one thread")
    rows = []
    for text in cases:
        r = measure(*parse_case(text), mode, rounds)
        rows.append(r)
        print(f"{r['n']:>4} {r['case']:<13} {r['precision']:<8} eager {r['eager_ms']:8.1f} ms, "
              f"compiled {r['compiled_ms']:8.1f} ms: {r['speedup']:.2f}x "
              f"(compiled in {r['compile_s']:.0f} s)", flush=True)
    torch.set_num_threads(threads)
    return keep_record(rows, command, record_path, "compile" if docs else None, docs_block)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", default=list(DEFAULT_CASES),
                   help="case:n:precision, the case one of benchmarks.scale_bench.CASES")
    p.add_argument("--mode", default="default", help="torch.compile's mode")
    p.add_argument("--rounds", type=int, default=6)
    record_arguments(p, RECORD)
    a, command = parse_with_command(p, argv, "benchmarks.compile_bench")
    return run(a.cases, a.mode, a.rounds, a.record, a.write_docs, command)


if __name__ == "__main__":
    main()
