"""``make bench``: every benchmark of the project, ratios measured side by side in one run."""

from __future__ import annotations

import argparse

import torch

from . import (
    algo_bench,
    compile_bench,
    env_bench,
    inference_bench,
    live_rows_bench,
    scale_bench,
    td3_floor,
    train_bench,
)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batches", default="1,64,256")
    parser.add_argument("--only", choices=["env", "train", "floor", "algos", "inference", "scale", "compile", "live_rows"], default=None)
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: torch's choice, the machine's cores)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    batches = tuple(int(b) for b in args.batches.split(","))
    if args.only in (None, "env"):
        env_bench.run(batches=batches, device=args.device)
    if args.only in (None, "train"):
        train_bench.main([] if args.threads is None else ["--threads", str(args.threads)])
    if args.only in (None, "floor"):
        # TD3's update beside the plainest torch update of the same arithmetic (one thread)
        td3_floor.main(["--updates", "20", "--rounds", "5"])
    if args.only in (None, "algos"):
        # EMFAC's overhead over ITD3 (training and frozen) at 20 per side, and the
        # sequential update's cost (HATD3) at 10, 20 and 50 per side
        algo_bench.run(scales=(20,))
        algo_bench.run(scales=(10, 50), variants=["itd3", "matd3", "hatd3"])
    if args.only in (None, "inference"):
        # single-observation latency of one defender's actor (torch, TorchScript, ONNX Runtime)
        inference_bench.run()
    if args.only in (None, "scale"):
        # the cost model: FLOPs, ms and the share of the matmul peak per update against n,
        # and f_att's fused pair kernels against eager (one thread)
        scale_bench.main(["--scales", "5", "20", "50", "--pairs", "50"])
    if args.only in (None, "compile"):
        # the update with its losses under torch.compile beside eager (one thread)
        compile_bench.main([])
    if args.only in (None, "live_rows"):
        # the masked update on every row beside the rows the done mask keeps (one thread)
        live_rows_bench.main([])
    if args.device == "cpu" and torch.cuda.is_available():
        print("(a GPU is present: rerun with --device cuda --batches 256,1024,4096)")


if __name__ == "__main__":
    import signal
    import sys

    signalled = []

    def _stop(signum, frame):
        signalled.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        main()
    except BaseException:
        # Ctrl-C inside torch code can surface as another exception: say what happened
        if not signalled:
            raise
        print("benchmark interrupted; the numbers printed so far stand", file=sys.stderr)
        sys.exit(130)
