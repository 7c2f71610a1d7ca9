"""The trainer beside the libraries a user would reach for, on the same work.

    .venv/bin/python -m benchmarks.peers [--seeds 0] [--steps 20000] [--write-docs]

Case ``pendulum_sb3``: TD3 on gymnasium's Pendulum-v1, ``itd3_pendulum`` against
Stable-Baselines3's TD3 with the same settings key by key (``benchmarks/peer_sb3.py`` lists
them), both on one torch thread, one after the other, their order alternating from seed to
seed. Each side prints its wall time, environment steps and gradient updates per second, and
the return of its final policy on one shared deterministic evaluation
(``benchmarks/peer_eval.py``: the same 20 seeded episodes for both).

A peer lives in its own virtual environment under ``.peers/<name>/``, made on first use
(torch by its exact version first, so pip takes the local CPU wheel); a peer that cannot be
installed is skipped with the reason. ``--write-docs`` writes the table between
``<!-- peers:pendulum_sb3 -->`` and ``<!-- /peers:pendulum_sb3 -->`` in docs/performance.md.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PEERS_DIR = ROOT / ".peers"


def _gymnasium_version() -> str:
    import gymnasium

    return gymnasium.__version__


PEERS = {  # name: the packages of its virtual environment, torch first
    "sb3": lambda: ["torch==2.13.0", "stable-baselines3>=2.3,<3",
                    f"gymnasium=={_gymnasium_version()}"],
}


def peer_python(name: str) -> Path | str:
    """The peer's interpreter, its virtual environment made when missing; or why not."""
    venv = PEERS_DIR / name
    python = venv / "bin" / "python"
    if (venv / ".installed").exists():
        return python
    packages = PEERS[name]()
    try:
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True,
                       capture_output=True, text=True)
        for pkg in packages:  # one at a time: torch by exact version before anything asks
            subprocess.run([str(python), "-m", "pip", "install", "--quiet", pkg], check=True,
                           capture_output=True, text=True)
    except subprocess.CalledProcessError as e:
        tail = (e.stderr or e.stdout or "").strip().splitlines()[-1:] or ["(no output)"]
        return f"cannot install {name} ({' '.join(map(str, e.cmd[-1:]))}): {tail[0]}"
    (venv / ".installed").write_text("\n".join(packages) + "\n")
    return python


def run_ours(seed: int, steps: int, eval_episodes: int, eval_seed: int) -> dict:
    """``itd3_pendulum`` for ``steps`` environment steps on one thread, then the shared
    evaluation of its deterministic actor."""
    import numpy as np
    import torch
    from tensordict import TensorDict

    from emfac.recipes import compose
    from emfac.torchrl_envs import GROUP
    from emfac.trainer import start_run

    from .peer_eval import evaluate

    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose("itd3_pendulum", [
            f"seed={seed}", f"trainer.total_frames={steps}", "trainer.num_threads=1",
            f"run.root={tmp}", "trainer.progress=false", "checkpoint.save_buffer=false",
            # its own evaluation off: the shared one below scores both sides
            "eval.every_frames=0", "eval.episodes=1", "eval.num_envs=1"])
        trainer = start_run(cfg)
        start = time.perf_counter()
        summary = trainer.train()
        wall = time.perf_counter() - start
        actor = trainer.actor
        import gymnasium as gym

        space = gym.make("Pendulum-v1").action_space
        low, high = space.low.astype(np.float32), space.high.astype(np.float32)

        @torch.no_grad()
        def policy(obs):
            td = TensorDict({(GROUP, "observation"):
                             torch.as_tensor(obs, dtype=torch.float32).view(1, 1, -1)}, [1])
            a = actor(td).get((GROUP, "action")).view(-1).numpy()
            return low + (a + 1) / 2 * (high - low)  # TorchRL's ActionScaling, as trained

        ev = evaluate(policy, episodes=eval_episodes, seed=eval_seed)
    return {"side": "emfac itd3_pendulum", "seed": seed, "steps": steps, "wall_s": wall,
            "updates": summary["updates"], **ev}


def run_peer(python: Path, seed: int, steps: int, eval_episodes: int, eval_seed: int) -> dict:
    out = subprocess.run(
        [str(python), str(ROOT / "benchmarks" / "peer_sb3.py"), "--seed", str(seed),
         "--steps", str(steps), "--eval-episodes", str(eval_episodes),
         "--eval-seed", str(eval_seed)],
        check=True, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return json.loads(out.stdout.strip().splitlines()[-1])


def table(rows: list[dict]) -> str:
    episodes = rows[0]["episodes"] if rows else 0
    header = ("| side | seed | steps | updates | wall (s) | steps/s | updates/s | "
              f"return ({episodes} episodes, shared evaluation) |")
    lines = [header, "|" + "---|" * 8]
    for r in rows:
        lines.append(f"| {r['side']} | {r['seed']} | {r['steps']} | {r['updates']} | "
                     f"{r['wall_s']:.0f} | {r['steps'] / r['wall_s']:.1f} | "
                     f"{r['updates'] / r['wall_s']:.1f} | "
                     f"{r['return_mean']:.0f} ± {r['return_std']:.0f} |")
    return "\n".join(lines) + "\n"


def write_docs(text: str, path: Path = ROOT / "docs" / "performance.md",
               name: str = "pendulum_sb3") -> None:
    from emfac.experiments.store_reading import fill_blocks

    doc = path.read_text()
    if f"<!-- peers:{name} -->" not in doc:
        raise SystemExit(f"{path} has no <!-- peers:{name} --> block")
    path.write_text(fill_blocks(doc, {name: text}, prefix="peers"))


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(prog="python -m benchmarks.peers", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--eval-seed", type=int, default=100_000)
    p.add_argument("--write-docs", action="store_true")
    a = p.parse_args(argv)
    python = peer_python("sb3")
    if isinstance(python, str):
        print(f"skipping pendulum_sb3: {python}")
        return []
    rows = []
    for i, seed in enumerate(a.seeds):
        sides = [(run_ours, ()), (run_peer, (python,))]
        for fn, head in (sides if i % 2 == 0 else sides[::-1]):
            rows.append(fn(*head, seed, a.steps, a.eval_episodes, a.eval_seed))
            r = rows[-1]
            print(f"{r['side']}, seed {seed}: {r['wall_s']:.0f} s, "
                  f"{r['steps'] / r['wall_s']:.1f} steps/s, return {r['return_mean']:.1f}")
    text = table(rows)
    load = os.getloadavg()
    note = (f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load "
            f"average {load[0]:.1f} at the end; command: `python -m benchmarks.peers --seeds "
            f"{' '.join(map(str, a.seeds))} --steps {a.steps}`.\n")
    print(text + note)
    if a.write_docs:
        write_docs(text + note)
    return rows


if __name__ == "__main__":
    main()
