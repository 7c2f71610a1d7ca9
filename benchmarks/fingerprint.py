"""Numbers that a refactoring must keep: a short run of every learning recipe, fingerprinted.

``python -m benchmarks.fingerprint --out before.json`` trains each recipe below at 5v5 for a
few hundred updates (fixed seed, one thread, a small fixed configuration) and records, per
recipe, a SHA-256 of the actor's parameters, every metrics row without its timings (losses and
training outcomes to 6 significant digits), and the final evaluation. ``--check before.json``
trains again and names every recipe whose fingerprint differs; it exits 1 if any does.

A code change that is meant to keep the numbers (a redesign, a faster update) must pass
``--check`` against a file written before it; one meant to change them (a new default) says so
in its own commit. ``benchmarks/fingerprints-5v5.json`` holds the fingerprints of the code on
``main`` as of its last commit, written on a 2-core x86 CPU with torch 2.13 (another CPU or
torch build may round differently: write your own reference there first). Every update of a learner runs the same code from the first one on, so a
short run tells the same as a long one, in a fraction of the time.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

# (name, recipe, overrides): every learner and update rule, the paper's team critic, EMFAC's
# frozen path (freeze_after reached inside the run) and the done-agent mask
CASES = [
    ("iddpg", "iddpg_5v5", ()),
    ("itd3", "itd3_5v5", ()),
    ("maddpg", "maddpg_5v5", ()),
    ("matd3", "matd3_5v5", ()),
    ("haddpg", "haddpg_5v5", ()),
    ("hatd3", "hatd3_5v5", ()),
    ("hatd3_team", "hatd3_5v5", ("algo.loss=td3_team", "algo.critic_input=global",
                                 "algo.share_params=false")),
    ("haddpg_team", "haddpg_5v5", ("algo.loss=ddpg_team", "algo.critic_input=global")),
    ("mtmfac", "mtmfac_5v5", ()),
    ("emfac", "emfac_5v5", ()),
    ("emfac_frozen", "emfac_5v5", ("algo.emfac.freeze_after=100",)),
    ("emfac_wo_emf", "emfac_wo_emf_5v5", ()),
    ("emfac_wo_att_a", "emfac_wo_att_a_5v5", ()),
    ("emfac_wo_att_s", "emfac_wo_att_s_5v5", ()),
    ("emfac_wo_att_as", "emfac_wo_att_as_5v5", ()),
    ("itd3_mask", "itd3_5v5", ("algo.mask_done_agents=true",)),
    ("hatd3_mask", "hatd3_5v5", ("algo.mask_done_agents=true",)),
    ("dagger", "dagger_5v5", ()),
]

# 16 games, 2 048 random frames, then 7 batches of 64 updates: 448 updates per run
SHORT = (
    "env.num_envs=16", "trainer.total_frames=8192", "trainer.init_random_frames=2048",
    "trainer.learning_starts=2048", "trainer.num_threads=1", "trainer.progress=false",
    "eval.episodes=8", "eval.num_envs=8", "eval.every_frames=4096",
    "checkpoint.every_frames=100000", "checkpoint.save_buffer=false",
    "logger.every_frames=2048",
)
TIMINGS = ("wall_time", "fps", "ups")


def fingerprint(recipe: str, overrides, root: Path) -> dict:
    import torch

    from emfac.recipes import compose
    from emfac.trainer import start_run

    torch.set_num_threads(1)
    trainer = start_run(compose(recipe, [*SHORT, *overrides, f"run.root={root}"]))
    summary = trainer.train()
    h = hashlib.sha256()
    for name, p in sorted(trainer.actor.state_dict().items()):
        h.update(name.encode())
        h.update(p.detach().contiguous().numpy().tobytes())
    lines = (trainer.run_dir / "metrics.csv").read_text().splitlines()
    head = lines[0].split(",")
    keep = [i for i, c in enumerate(head) if c not in TIMINGS]
    rows = [",".join(r.split(",")[i] for i in keep) for r in lines]
    return {"actor_sha256": h.hexdigest(), "updates": summary["updates"], "metrics": rows,
            "eval": {k: summary[k] for k in ("success_rate", "collision_rate", "test_reward")}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, help="write the fingerprints here")
    p.add_argument("--check", type=Path, help="compare against fingerprints written before")
    p.add_argument("--only", nargs="*", help="case names (default: all)")
    args = p.parse_args(argv)
    if not (args.out or args.check):
        p.error("give --out FILE or --check FILE")
    from tqdm import tqdm

    cases = [c for c in CASES if not args.only or c[0] in args.only]
    got = {}
    with tempfile.TemporaryDirectory() as root:
        for name, recipe, overrides in tqdm(cases, desc="fingerprints", unit="run"):
            got[name] = fingerprint(recipe, overrides, Path(root))
    if args.out:
        args.out.write_text(json.dumps(got, indent=1) + "\n")
    if not args.check:
        return 0
    want = json.loads(args.check.read_text())
    bad = []
    for name, fp in got.items():
        if name not in want:
            print(f"{name}: not in {args.check}")
            continue
        diff = [k for k in fp if fp[k] != want[name].get(k)]
        print(f"{name}: {'same' if not diff else 'DIFFERS in ' + ', '.join(diff)}")
        if diff:
            bad.append(name)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
