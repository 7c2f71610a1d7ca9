"""What an algorithm costs beside ITD3, measured side by side in one run.

For each algorithm and scale: collection frames/s with the exploring actor, gradient
updates/s of the full update (sample, critic, delayed actor, soft update, auxiliary
losses), and the resulting wall time per collected frame at the recipe's replay ratio
(``updates_per_batch / frames_per_batch``); the last column divides by ITD3's at the same
scale. ``emfac (frozen)`` is EMFAC once its representation modules are frozen
(``algo.emfac.freeze_after=0``); ``emfac (every 4)`` runs one representation step every 4 RL
updates; ``hatd3`` shows the cost of the sequential actor update.

The update timings are interleaved: round after round, every variant runs a few updates in
turn, and each variant's rate is its median over the rounds, so load that comes and goes on a
shared machine hits every variant alike.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from emfac.recipes import compose
from emfac.trainer import Trainer

from .train_bench import collector_fps

VARIANTS = {
    "itd3": ("itd3", []),
    "emfac (training E_a, f_att)": ("emfac", []),
    "emfac (frozen)": ("emfac", ["algo.emfac.freeze_after=0"]),
    "emfac (every 4)": ("emfac", ["algo.emfac.every=4"]),
    "matd3": ("matd3", []),
    "hatd3": ("hatd3", []),
    "mtmfac": ("mtmfac", []),
}


def interleaved_updates_per_s(trainers: list, rounds: int = 8, per_round: int = 4) -> list:
    """Median updates/s of each trainer, timed in alternation (see the module docstring)."""
    samples = []
    for tr in trainers:
        with torch.no_grad():
            td = tr.env.rollout(64, tr.explore, break_when_any_done=False)
        tr.buffer.extend(td)
        for b in tr.buffer.sample_many(4):  # warm-up
            tr.update(b)
        samples.append([])
    for _ in range(rounds):
        for tr, times in zip(trainers, samples):
            batches = list(tr.buffer.sample_many(per_round))
            t = time.perf_counter()
            for b in batches:
                tr.update(b)
            times.append(per_round / (time.perf_counter() - t))
    return [statistics.median(t) for t in samples]


def run(scales=(20,), variants=None, rounds=8) -> list[dict]:
    rows = []
    print("\nAlgorithms: wall time per frame at the recipe's replay ratio, beside ITD3's")
    print(f"{'scale':>6} {'algorithm':<28} {'frames/s':>9} {'updates/s':>10} {'ms/frame':>9} "
          f"{'x ITD3':>7}")
    for n in scales:
        names = list(variants or VARIANTS)
        trainers, fps = [], []
        for name in names:
            algo, extra = VARIANTS[name]
            cfg = compose(f"{algo}_{n}v{n}", ["trainer.progress=false", *extra])
            threads = torch.get_num_threads()
            trainers.append(Trainer(cfg))
            torch.set_num_threads(threads)
            fps.append(collector_fps(trainers[-1], batches=2))
        ups = interleaved_updates_per_s(trainers, rounds)
        base = None
        for name, tr, f, u in zip(names, trainers, fps, ups):
            ratio = int(tr.cfg.trainer.updates_per_batch) / int(tr.cfg.trainer.frames_per_batch)
            ms = 1e3 * (1 / f + ratio / u)
            base = base or ms
            rows.append({"scale": n, "algo": name, "fps": f, "ups": u, "ms_per_frame": ms,
                             "vs_itd3": ms / base})
            print(f"{n:>6} {name:<28} {f:>9.0f} {u:>10.1f} {ms:>9.3f} {ms / base:>7.2f}",
                  flush=True)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scales", type=int, nargs="+", default=[20])
    p.add_argument("--variants", nargs="+", default=None, choices=list(VARIANTS))
    p.add_argument("--rounds", type=int, default=8)
    a = p.parse_args(argv)
    return run(a.scales, a.variants, a.rounds)


if __name__ == "__main__":
    main()
