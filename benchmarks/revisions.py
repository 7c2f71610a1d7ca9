"""This checkout beside a git revision of itself, side by side in one run: the learners'
update and the environment step.

    .venv/bin/python -m benchmarks.revisions REV [--cases update large env] [--rounds 3]
        [--this key=value ...]

``REV`` (a commit, a tag, ``HEAD~3``) is exported with ``git archive`` into
``.bench/<commit>/`` (made once, ignored by git) and each measurement runs in a child
process whose ``PYTHONPATH`` points at one tree or the other, one torch thread each. The two
sides alternate ``--rounds`` times, so load that comes and goes on a shared machine falls on
both; the table gives the median of the rounds and the ratio (REV / this checkout: above 1
means this checkout is faster).

Cases: ``update`` times one gradient update (``Trainer.update`` on replay samples of the
same seeded rollout) of ITD3 at 5v5 and 20v20 and of EMFAC at 20v20, while E_a and f_att
train and once they are frozen (``algo.emfac.freeze_after=0``); ``large`` the same at 50 per
side (ITD3, EMFAC training and frozen); ``env`` times the batched environment step at 50 per
side and batch 256, every fault off, with random actions. Each side runs its recipes as they
are, so the ``large`` cases set this checkout's 50v50 default (bfloat16) against the
revision's. ``--this`` adds overrides to this checkout's side only
(``trainer.precision=float32``: this checkout's float32 update against the revision's). The children use only what every revision has (``compose``,
``Trainer``, ``PerimeterDefenseEnv``).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

UPDATE_CASES = {
    "ITD3 5v5": ("itd3_5v5", []),
    "ITD3 20v20": ("itd3_20v20", []),
    "EMFAC 20v20, training E_a and f_att": ("emfac_20v20", []),
    "EMFAC 20v20, frozen": ("emfac_20v20", ["algo.emfac.freeze_after=0"]),
}
LARGE_CASES = {
    "ITD3 50v50": ("itd3_50v50", []),
    "EMFAC 50v50, training E_a and f_att": ("emfac_50v50", []),
    "EMFAC 50v50, frozen": ("emfac_50v50", ["algo.emfac.freeze_after=0"]),
}
ENV_CASES = {"environment step, 50v50 x 256, faults off": (50, 256)}

CHILD = r'''
import json, sys, time, torch
torch.set_num_threads(1)
what, args = sys.argv[1], json.loads(sys.argv[2])
if what == "update":
    from emfac.recipes import compose
    from emfac.trainer import Trainer
    tr = Trainer(compose(args["recipe"], ["trainer.progress=false", *args["overrides"]]))
    torch.manual_seed(0)
    with torch.no_grad():
        td = tr.env.rollout(64, tr.explore, break_when_any_done=False)
    tr.buffer.extend(td)
    batches = [tr.buffer.sample() for _ in range(args["warmup"] + args["reps"])]
    for b in batches[:args["warmup"]]:
        tr.update(b)
    start = time.perf_counter()
    for b in batches[args["warmup"]:]:
        tr.update(b)
    print(json.dumps({"ms": (time.perf_counter() - start) / args["reps"] * 1e3}))
else:
    from perimeter_defense import GROUP, PerimeterDefenseEnv
    n, batch = args["n"], args["batch"]
    env = PerimeterDefenseEnv(n, batch_size=(batch,), seed=0)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    actions = [torch.rand(batch, n, 2, generator=gen) * 2 - 1 for _ in range(8)]
    for k in range(3):
        td.set((GROUP, "action"), actions[k])
        _, td = env.step_and_maybe_reset(td)
    start = time.perf_counter()
    for k in range(args["reps"]):
        td.set((GROUP, "action"), actions[k % 8])
        _, td = env.step_and_maybe_reset(td)
    print(json.dumps({"ms": (time.perf_counter() - start) / args["reps"] * 1e3}))
'''


def export(rev: str) -> Path:
    """``rev``'s tree under ``.bench/<commit>/`` (exported once)."""
    sha = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=ROOT,
                         capture_output=True, text=True, check=False)
    if sha.returncode:
        raise SystemExit(f"benchmarks.revisions: no such revision {rev!r} in {ROOT}")
    sha = sha.stdout.strip()
    dest = ROOT / ".bench" / sha[:12]
    if not (dest / "emfac").is_dir():
        dest.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile() as f:
            subprocess.run(["git", "archive", "--format=tar", sha], cwd=ROOT, stdout=f,
                           check=True)
            f.seek(0)
            with tarfile.open(fileobj=f) as tar:
                tar.extractall(dest, filter="data")
    return dest


def measure(tree: Path, what: str, args: dict) -> float:
    """Milliseconds per call of ``what`` in ``tree``, from a fresh child process."""
    env = {**os.environ, "PYTHONPATH": f"{tree / 'envs'}{os.pathsep}{tree}",
           "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", CHILD, what, json.dumps(args)], env=env,
                         cwd=tree, capture_output=True, text=True, check=False)
    if out.returncode:
        raise RuntimeError(f"{what} {args} in {tree} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])["ms"]


def run(rev: str, cases=("update", "env"), rounds: int = 3, reps: int = 8,
        this_overrides=()) -> list[dict]:
    old = export(rev)
    jobs = []
    for case, table in (("update", UPDATE_CASES), ("large", LARGE_CASES)):
        if case in cases:
            jobs += [(name, "update", {"recipe": r, "overrides": o, "warmup": 3, "reps": reps})
                     for name, (r, o) in table.items()]
    if "env" in cases:
        jobs += [(name, "env", {"n": n, "batch": b, "reps": 10 * reps})
                 for name, (n, b) in ENV_CASES.items()]
    rows = []
    print(f"\n{rev} ({old.name}) beside this checkout"
          f"{' with ' + ' '.join(this_overrides) if this_overrides else ''}: ms per call, "
          f"median of {rounds} alternated rounds, 1 thread each")
    print(f"{'case':<40} {rev:>12} {'this':>10} {'ratio':>7}")
    for name, what, args in jobs:
        times = {"rev": [], "this": []}
        for r in range(rounds):
            order = (("rev", old), ("this", ROOT)) if r % 2 == 0 else (("this", ROOT), ("rev", old))
            for side, tree in order:
                mine = {**args, "overrides": [*args["overrides"], *this_overrides]} \
                    if side == "this" and what == "update" else args
                times[side].append(measure(tree, what, mine))
        a, b = statistics.median(times["rev"]), statistics.median(times["this"])
        rows.append({"case": name, "rev_ms": a, "this_ms": b, "ratio": a / b,
                     "rounds": times})
        print(f"{name:<40} {a:>12.1f} {b:>10.1f} {a / b:>7.2f}", flush=True)
    print(f"load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return rows


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("rev", help="the git revision to measure beside this checkout")
    p.add_argument("--cases", nargs="+", choices=["update", "large", "env"],
                   default=["update", "env"])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--reps", type=int, default=8, help="updates per measurement (x10 steps)")
    p.add_argument("--this", nargs="*", default=[], metavar="KEY=VALUE",
                   help="overrides for this checkout's side only")
    p.add_argument("--json", default=None, help="also write the rows here")
    a = p.parse_args(argv)
    rows = run(a.rev, a.cases, a.rounds, a.reps, tuple(a.this))
    if a.json:
        from emfac.experiments.job_store import provenance

        argv = sys.argv[1:] if argv is None else list(argv)
        record = {"command": " ".join(["python -m benchmarks.revisions", *argv]),
                  "rev": a.rev, "this_overrides": a.this, "machine": provenance(),
                  "rows": rows}
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
