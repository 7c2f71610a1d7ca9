"""What an algorithm costs beside ITD3, measured side by side in one run.

For each algorithm and scale: collection frames/s with the exploring actor, gradient
updates/s of the full update (sample, critic, delayed actor, soft update, auxiliary
losses), and the resulting wall time per collected frame at the recipe's replay ratio
(``updates_per_batch / frames_per_batch``); the last column divides by ITD3's at the same
scale. ``emfac (frozen)`` is EMFAC once its representation modules are frozen
(``algo.emfac.freeze_after=0``); ``hatd3`` shows the cost of the sequential actor update.
"""

from __future__ import annotations

import argparse

import torch

from emfac.recipes import compose
from emfac.trainer import Trainer

from .train_bench import collector_fps, updates_per_s

VARIANTS = {
    "itd3": ("itd3", []),
    "emfac (training E_a, f_att)": ("emfac", []),
    "emfac (frozen)": ("emfac", ["algo.emfac.freeze_after=0"]),
    "matd3": ("matd3", []),
    "hatd3": ("hatd3", []),
    "mtmfac": ("mtmfac", []),
}


def run(scales=(20,), variants=None, updates=24) -> list[dict]:
    rows = []
    print("\nAlgorithms: wall time per frame at the recipe's replay ratio, beside ITD3's")
    print(f"{'scale':>6} {'algorithm':<28} {'frames/s':>9} {'updates/s':>10} {'ms/frame':>9} "
          f"{'x ITD3':>7}")
    for n in scales:
        base = None
        for name in variants or VARIANTS:
            algo, extra = VARIANTS[name]
            cfg = compose(f"{algo}_{n}v{n}", ["trainer.progress=false", *extra])
            tr = Trainer(cfg)
            threads = torch.get_num_threads()
            fps = collector_fps(tr, batches=2)
            ups = updates_per_s(tr, updates)
            torch.set_num_threads(threads)
            ratio = int(cfg.trainer.updates_per_batch) / int(cfg.trainer.frames_per_batch)
            ms = 1e3 * (1 / fps + ratio / ups)
            base = base or ms
            rows.append(dict(scale=n, algo=name, fps=fps, ups=ups, ms_per_frame=ms,
                             vs_itd3=ms / base))
            print(f"{n:>6} {name:<28} {fps:>9.0f} {ups:>10.1f} {ms:>9.3f} {ms / base:>7.2f}",
                  flush=True)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scales", type=int, nargs="+", default=[20])
    p.add_argument("--updates", type=int, default=24)
    a = p.parse_args(argv)
    return run(a.scales, updates=a.updates)


if __name__ == "__main__":
    main()
