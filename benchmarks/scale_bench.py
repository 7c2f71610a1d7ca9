"""What one update and one frame cost against the number of agents: the cost model.

    .venv/bin/python -m benchmarks.scale_bench [--scales 5 10 20 30 50 100]
        [--cases itd3 mtmfac emfac emfac_frozen] [--precision float32 bfloat16]
        [--pairs 20 50 100] [--updates 6] [--record results/bench/scale.json]
        [--write-docs]

For each scale and case, at one thread: the FLOPs of one gradient update (counted by
``torch.utils.flop_counter.FlopCounterMode``: the matrix products, which are nearly all of
the arithmetic), the milliseconds per update (the median of ``--updates`` updates on drawn
minibatches, the precisions of a case alternated update by update on one trainer, so their
ratio is side by side), the share of this core's matmul peak at the update's precision (the
fastest of the ``PEAK_SHAPES`` products, measured in this process), the frames collected per
second by the exploring actor, the replay's bytes per frame and the run's peak memory (the replay at capacity, four copies of the parameters and
the update's saved activations, measured with ``torch.autograd.graph.saved_tensors_hooks``).

bfloat16 rows are timed only where the core multiplies bfloat16 natively
(``emfac.precision.native_bfloat16``): elsewhere torch emulates it, and the peak line says how
much slower. ``emfac`` is EMFAC while E_a and f_att train; ``emfac_frozen`` after they freeze
(``algo.emfac.freeze_after=0``). Each case runs its recipe as it is (the scale files from 30
per side on set ``algo.emfac.pair_kernels=fused``).

``--pairs`` adds the side-by-side ratio of EMFAC's update with f_att's pairs eager and fused
(``algo.emfac.pair_kernels``), training and frozen, timed in alternation
(``benchmarks.algo_bench.interleaved_updates_per_s``). ``--record`` writes every number with
the machine that gave it; ``--write-docs`` draws the ``<!-- bench:scale -->`` block of
docs/performance.md and docs/figures/cost_vs_n.png from that record.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from emfac.memory import fmt_bytes, parameter_bytes
from emfac.precision import native_bfloat16, update_precision
from emfac.recipes import compose
from emfac.trainer import Trainer

from .algo_bench import interleaved_updates_per_s
from .train_bench import collector_fps

ROOT = Path(__file__).resolve().parent.parent
RECORD = ROOT / "results" / "bench" / "scale.json"
FIGURE = ROOT / "docs" / "figures" / "cost_vs_n.png"

CASES = {
    "itd3": ("itd3", []),
    "mtmfac": ("mtmfac", []),
    "emfac": ("emfac", []),
    "emfac_frozen": ("emfac", ["algo.emfac.freeze_after=0"]),
}
DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}


PEAK_SHAPES = ((5120, 256, 256), (12800, 256, 256), (2048, 2048, 2048))
"""The products the peak is the best of: a 20v20 and a 50v50 minibatch of a shared network
through a hidden layer of 256, and a large square product (the library's best case)."""


def matmul_peak(dtype: torch.dtype, shapes=PEAK_SHAPES, seconds: float = 1.0) -> float:
    """GFLOP/s of the fastest ``(m, k) @ (k, n)`` product of ``shapes`` at ``dtype``: for
    each, the best timing over about ``seconds`` (the best, as the load of a shared core only
    slows it)."""
    rates = []
    for m, k, n in shapes:
        a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
        a @ b
        best, start = math.inf, time.perf_counter()
        while time.perf_counter() - start < seconds:
            t = time.perf_counter()
            a @ b
            best = min(best, time.perf_counter() - t)
        rates.append(2 * m * k * n / best / 1e9)
    return max(rates)


def saved_activation_bytes(fn) -> int:
    """Bytes of the distinct tensors autograd saves while ``fn()`` runs (its peak, less the
    transient buffers)."""
    seen: dict = {}

    def pack(t):
        if t.device.type == "cpu" and t.numel():
            key = (t.untyped_storage().data_ptr(), t.dtype)
            seen[key] = max(seen.get(key, 0), t.untyped_storage().nbytes())
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        fn()
    return sum(seen.values())


def filled_trainer(recipe: str, extra: list[str]) -> Trainer:
    cfg = compose(recipe, ["trainer.progress=false", "trainer.num_threads=1", *extra])
    tr = Trainer(cfg)
    steps = max(8, math.ceil(2 * int(cfg.trainer.batch_size) / int(cfg.env.num_envs)))
    with torch.no_grad():
        tr.buffer.extend(tr.env.rollout(steps, tr.explore, break_when_any_done=False))
    return tr


def measure(n: int, case: str, dtypes: list, updates: int, peaks: dict) -> list[dict]:
    """One row per precision in ``dtypes``: one trainer, whose updates run at each precision
    in turn (``updates`` rounds), so that load which comes and goes on a shared machine falls
    on every precision alike and the rows' ratio is side by side."""
    algo, extra = CASES[case]
    tr = filled_trainer(f"{algo}_{n}v{n}", extra)
    batches = tr.buffer.sample_many(len(dtypes) * updates + 4)
    for b in batches[:2]:  # warm-up (the delayed actor step falls on every other update)
        for dtype in dtypes:
            tr.precision = dtype
            tr.update(b)
    tr.precision = torch.float32
    with FlopCounterMode(display=False) as counter:
        tr.update(batches[2])
        tr.update(batches[3])
    flops = counter.get_total_flops() / 2  # the same products at every precision
    times = {dtype: [] for dtype in dtypes}
    for r, b in enumerate(batches[4:]):
        # the trainer's fallback line aside: the benchmark sets and says which it ran
        tr.precision = dtype = dtypes[r % len(dtypes)]
        t = time.perf_counter()
        tr.update(b)
        times[dtype].append(time.perf_counter() - t)
    frame = tr.env.fake_tensordict().reshape(-1)[0]
    replay = tr.buffer.bytes_at_capacity(frame, tr.learner.obs_feature_bytes)
    nets = parameter_bytes(tr.learner) + parameter_bytes(tr.actor)
    fps = collector_fps(tr, batches=1)  # the exploring actor runs float32 at any precision
    rows = []
    for dtype in dtypes:
        ms = 1e3 * statistics.median(times[dtype])
        with update_precision(dtype, tr.device):
            act = saved_activation_bytes(lambda: tr.learner.update(batches[0]))
        name = str(dtype).removeprefix("torch.")
        rows.append({"n": n, "case": case, "precision": name, "gflop": flops / 1e9, "ms": ms,
                     "peak_share": flops / (ms / 1e3) / (peaks[name] * 1e9), "fps": fps,
                     "replay_bytes_per_frame": replay / int(tr.cfg.trainer.buffer_size),
                     "peak_bytes": replay + nets + act, "activation_bytes": act})
    return rows


def figure(rows: list[dict], path: str) -> None:
    """ms per update and a run's peak memory against n, one line per case, log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_ms, ax_mem) = plt.subplots(1, 2, figsize=(10, 4))
    for key in dict.fromkeys((r["case"], r["precision"]) for r in rows):
        rs = [r for r in rows if (r["case"], r["precision"]) == key]
        label = key[0] + ("" if key[1] == "float32" else f" ({key[1]})")
        ax_ms.plot([r["n"] for r in rs], [r["ms"] for r in rs], "o-", label=label)
        ax_mem.plot([r["n"] for r in rs], [r["peak_bytes"] / 1e9 for r in rs], "o-", label=label)
    for ax, ylabel in ((ax_ms, "ms per update (1 thread)"),
                       (ax_mem, "peak memory of a run, GB (replay 1e5 frames)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("defenders per side")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
    ax_ms.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def pair_kernel_ratios(scales=(20, 50, 100), rounds: int = 4) -> list[dict]:
    """EMFAC's update with the pairs eager beside fused, training and frozen, in alternation."""
    rows = []
    for n in scales:
        for case in ("emfac", "emfac_frozen"):
            _, extra = CASES[case]
            trainers = [filled_trainer(f"emfac_{n}v{n}", [*extra, f"algo.emfac.pair_kernels={k}"])
                        for k in ("eager", "fused")]
            torch.set_num_threads(1)
            for tr in trainers:  # the first call of a shape compiles: not timed
                tr.update()
            eager, fused = (1e3 / u for u in interleaved_updates_per_s(trainers, rounds, 3))
            rows.append({"n": n, "case": case, "eager_ms": eager, "fused_ms": fused,
                         "speedup": eager / fused})
            print(f"{n:>4} {case:<13} pairs eager {eager:8.1f} ms, fused {fused:8.1f} ms: "
                  f"{eager / fused:.2f}x", flush=True)
    return rows


def machine() -> dict:
    from emfac.experiments.job_store import provenance

    info = provenance()
    info["capability"] = torch.backends.cpu.get_cpu_capability()
    info["native_bfloat16"] = native_bfloat16(torch.device("cpu"))
    return info


def docs_block(record: dict) -> str:
    """The ``bench:scale`` block of docs/performance.md from a record."""
    m, peaks = record["machine"], record["peak_gflops"]
    lines = [
        (f"`{record.get('command', 'python -m benchmarks.scale_bench')}`, one thread, {m['cpu']} ({m['capability']}), torch {m['torch']}, commit "
        f"{(m['commit'] or '?')[:7]}{' (dirty)' if m['dirty'] else ''}. Matmul peak "
        f"(the best of {', '.join('x'.join(map(str, s)) for s in PEAK_SHAPES)}): "
        f"{peaks['float32']:.0f} GFLOP/s float32, {peaks['bfloat16']:.0f} "
        f"bfloat16 ({'native' if m['native_bfloat16'] else 'emulated: no AVX512-BF16 or AMX'})."),
        "",
        ("| n | case | precision | GFLOP / update | ms / update | x float32 | share of peak "
        "| frames/s | replay kB / frame | peak memory |"),
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    fp32 = {(r["n"], r["case"]): r["ms"] for r in record["rows"] if r["precision"] == "float32"}
    for r in record["rows"]:
        base = fp32.get((r["n"], r["case"]))
        speed = f"{base / r['ms']:.2f}" if base and r["precision"] != "float32" else "-"
        lines.append(f"| {r['n']} | {r['case']} | {r['precision']} | {r['gflop']:.2f} | "
                     f"{r['ms']:.0f} | {speed} | {r['peak_share']:.2f} | {r['fps']:.0f} | "
                     f"{r['replay_bytes_per_frame'] / 1e3:.1f} | {fmt_bytes(r['peak_bytes'])} |")
    if record.get("pairs"):
        lines += ["", ("f_att's pairs eager against fused (`algo.emfac.pair_kernels`), EMFAC's "
                  "whole update, timed in alternation:"), "",
                  "| n | case | eager ms | fused ms | speed-up |", "|---|---|---|---|---|"]
        for r in record["pairs"]:
            lines.append(f"| {r['n']} | {r['case']} | {r['eager_ms']:.0f} | "
                         f"{r['fused_ms']:.0f} | {r['speedup']:.2f}x |")
    return "\n".join(lines) + "\n"


PERFORMANCE_DOC = ROOT / "docs" / "performance.md"


def fill_docs_block(name: str, block: str, path: Path = PERFORMANCE_DOC) -> None:
    """Replace the ``<!-- bench:<name> -->`` block of ``path`` (docs/performance.md) with
    ``block``, leaving every other block as it is."""
    from emfac.experiments.store_reading import fill_blocks

    doc = path.read_text()
    if f"<!-- bench:{name} -->" not in doc:
        raise SystemExit(f"{path} has no <!-- bench:{name} --> block")
    path.write_text(fill_blocks(doc, {name: block}, prefix="bench", keep_others=True))


def save_record(record: dict, path) -> None:
    """Write a benchmark's record as JSON, atomically (a killed run leaves the old one)."""
    from emfac.run_files import atomic_write

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write(Path(path), json.dumps(record, indent=1) + "\n")


def keep_record(rows: list, command: str, record_path=None, docs: str | None = None,
                docs_block=None) -> dict:
    """A benchmark's record: its ``rows`` with ``command`` and the machine, written to
    ``record_path`` when given, and with ``docs`` (a block name) its ``docs_block(record)``
    drawn into docs/performance.md."""
    record = {"command": command, "rows": rows, "machine": machine()}
    if record_path:
        save_record(record, record_path)
    if docs:
        fill_docs_block(docs, docs_block(record))
    return record


def record_arguments(parser, default_path: Path) -> None:
    """``--record`` and ``--write-docs``, the arguments every benchmark with a docs block has."""
    parser.add_argument("--record", type=Path, default=None,
                        help=f"write the numbers here ({default_path})")
    parser.add_argument("--write-docs", action="store_true",
                        help="draw the docs block from this run's record")


def parse_with_command(parser, argv, module: str):
    """``parser``'s arguments from ``argv`` (``sys.argv[1:]`` when None), and the command line
    that a record states: ``python -m <module> <argv>``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    return parser.parse_args(argv), " ".join([f"python -m {module}", *argv])


def machine_line(record: dict) -> str:
    """The command, the machine and the commit a record was measured with, for a docs block."""
    m = record["machine"]
    return (f"`{record['command']}`, one thread, {m['cpu']}, torch {m['torch']}, commit "
            f"{(m['commit'] or '?')[:7]}{' (dirty)' if m['dirty'] else ''}")


def write_docs(record: dict, path: Path = PERFORMANCE_DOC) -> None:
    fill_docs_block("scale", docs_block(record), path)
    figure(record["rows"], str(FIGURE))


def run(scales=(5, 10, 20, 30, 50, 100), cases=tuple(CASES), precisions=("float32",),
        updates: int = 6, pairs=(), record_path=None, docs: bool = False,
        command: str = "python -m benchmarks.scale_bench") -> dict:
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # one storage line per trainer
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    peaks = {p: matmul_peak(DTYPES[p]) for p in ("float32", "bfloat16")}
    native = native_bfloat16(torch.device("cpu"))
    print(f"\nCost against n, one thread; matmul peak {peaks['float32']:.0f} GFLOP/s float32, "
          f"{peaks['bfloat16']:.0f} bfloat16 ({'native' if native else 'emulated'})")
    print(f"{'n':>4} {'case':<13} {'prec':<8} {'GFLOP':>7} {'ms/upd':>8} {'peak':>5} "
          f"{'frames/s':>9} {'kB/frame':>9} {'peak mem':>9}")
    rows = []
    dtypes = [DTYPES[p] for p in precisions if p != "bfloat16" or native]
    for n in scales:
        for case in cases:
            # the core's speed drifts with the load of a shared machine: the peak is measured
            # again before every case, and every share is taken against the best of them
            for p in ("float32", "bfloat16"):
                peaks[p] = max(peaks[p], matmul_peak(DTYPES[p], seconds=0.2))
            for r in measure(n, case, dtypes, updates, peaks):
                rows.append(r)
                print(f"{n:>4} {case:<13} {r['precision']:<8} {r['gflop']:>7.2f} "
                      f"{r['ms']:>8.1f} {r['peak_share']:>5.2f} {r['fps']:>9.0f} "
                      f"{r['replay_bytes_per_frame'] / 1e3:>9.1f} "
                      f"{fmt_bytes(r['peak_bytes']):>9}", flush=True)
    if "bfloat16" in precisions and not native:
        print(f"(bfloat16 not timed: this core has no native bfloat16 matmuls, where the peak "
              f"is {peaks['float32'] / peaks['bfloat16']:.0f}x below float32's)")
    for r in rows:
        r["peak_share"] = r["gflop"] / (r["ms"] / 1e3) / peaks[r["precision"]]
    pair_rows = pair_kernel_ratios(pairs) if pairs else []
    torch.set_num_threads(threads)
    record = {"command": command, "rows": rows, "pairs": pair_rows, "peak_gflops": peaks,
              "machine": machine()}
    if record_path:
        save_record(record, record_path)
    if docs:
        write_docs(record)
    return record


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scales", type=int, nargs="+", default=[5, 10, 20, 30, 50, 100])
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    p.add_argument("--precision", nargs="+", default=["float32", "bfloat16"],
                   choices=list(DTYPES))
    p.add_argument("--pairs", type=int, nargs="*", default=[],
                   help="scales of the eager-against-fused pairs ratio (none by default)")
    p.add_argument("--updates", type=int, default=6)
    p.add_argument("--record", type=Path, default=None, help=f"write the numbers here ({RECORD})")
    p.add_argument("--write-docs", action="store_true",
                   help="draw the docs block and figure from this run's record")
    a, command = parse_with_command(p, argv, "benchmarks.scale_bench")
    return run(a.scales, a.cases, a.precision, a.updates, a.pairs, a.record, a.write_docs,
               command)


if __name__ == "__main__":
    main()
