"""``make bench``: every benchmark of the project, ratios measured side by side in one run."""

from __future__ import annotations

import argparse
import importlib.util

import torch

from . import env_bench


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batches", default="1,64,256")
    parser.add_argument("--only", choices=["env", "train"], default=None)
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: torch's choice, the machine's cores)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    batches = tuple(int(b) for b in args.batches.split(","))
    if args.only in (None, "env"):
        env_bench.run(batches=batches, device=args.device)
    if args.only in (None, "train") and importlib.util.find_spec("benchmarks.train_bench"):
        from . import train_bench

        train_bench.main()
    if args.device == "cpu" and torch.cuda.is_available():
        print("(a GPU is present: rerun with --device cuda --batches 256,1024,4096)")


if __name__ == "__main__":
    main()
