"""The trainer beside the libraries a user would reach for, on the same work.

    .venv/bin/python -m benchmarks.peers [--cases pendulum_sb3] [--seeds 0] [--steps 20000]
        [--write-docs]
    .venv/bin/python -m benchmarks.peers --cases navigation_benchmarl [--algos iddpg maddpg]
        [--seeds 0] [--frames 300000] [--write-docs]
    .venv/bin/python -m benchmarks.peers --cases game_stock [--scales 5 20] [--seeds 0]
        [--game-frames 98304] [--write-docs]

Case ``pendulum_sb3`` (the default): TD3 on gymnasium's Pendulum-v1, ``itd3_pendulum``
against Stable-Baselines3's TD3 with the same settings key by key (``benchmarks/peer_sb3.py``
lists them), scored on the same 20 seeded episodes.

Case ``navigation_benchmarl``: IDDPG and MADDPG on VMAS navigation (3 agents),
``iddpg_navigation`` and ``maddpg_navigation`` against BenchMARL's with the same settings key
by key (``benchmarks/peer_benchmarl.py`` lists them, and what could not be matched; the
overrides this trainer gets for them are ``NAVIGATION_OVERRIDES``), scored on the same 100
seeded VMAS games.

Case ``game_stock``: ITD3 on this game at 5v5 and 20v20, ``itd3_<n>v<n>`` against the same
recipe on the project's straightforward TorchRL pipeline (TorchRL's ``MultiAgentMLP`` and
unmodified ``TD3Loss``: ``benchmarks.train_bench.STOCK_OVERRIDES``, where the type enters as
the observation's scalar, not as a one-hot), scored by the recipe's own evaluation games.

In all, the two sides run on one torch thread, one after the other, their order alternating
from seed to seed (and from algorithm to algorithm). Each side prints its wall time,
environment frames and gradient updates per second, and the return of its final policy on one
shared deterministic evaluation (``benchmarks/peer_eval.py``).

A peer lives in its own virtual environment under ``.peers/<name>/``, made on first use
(torch by its exact version first, so pip takes the local CPU wheel); a peer that cannot be
installed is skipped with the reason.

Each side's row is kept as it finishes in ``results/peers/<case>.json`` (a later run of the
same side, algorithm, scale, seed and settings replaces it), so seeds run at different times
make one table and a stopped run loses only the side it was on. ``--write-docs`` writes the
case's table, every recorded row with this run's settings, between ``<!-- peers:<case> -->``
and ``<!-- /peers:<case> -->`` in docs/performance.md.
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

from emfac.recipes import PRECISIONS  # trainer.precision's values

ROOT = Path(__file__).resolve().parents[1]
PEERS_DIR = ROOT / ".peers"
RECORDS_DIR = ROOT / "results" / "peers"


def _version(module: str) -> str:
    """The version of ``module`` in this (the trainer's) environment."""
    return __import__(module).__version__


PEERS = {  # name: the packages of its virtual environment, torch first
    "sb3": lambda: ["torch==2.13.0", "stable-baselines3>=2.3,<3",
                    f"gymnasium=={_version('gymnasium')}"],
    # benchmarl's own requirements would let pip swap torch for a CUDA build (through
    # torchvision, which it does not import): it goes in without them, its torchrl (0.11, on
    # torch>=2.1) and the rest by hand
    "benchmarl": lambda: ["torch==2.13.0", "torchrl==0.11.1", "--no-deps benchmarl==1.5.2",
                          "tqdm", "hydra-core", f"vmas=={_version('vmas')}"],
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
            subprocess.run([str(python), "-m", "pip", "install", "--quiet", *pkg.split()],
                           check=True, capture_output=True, text=True)
    except subprocess.CalledProcessError as e:
        tail = (e.stderr or e.stdout or "").strip().splitlines()[-1:] or ["(no output)"]
        return f"cannot install {name} ({' '.join(map(str, e.cmd[-1:]))}): {tail[0]}"
    (venv / ".installed").write_text("\n".join(packages) + "\n")
    return python


def _ours(name: str, precision: str) -> str:
    """This trainer's side: ``emfac <recipe>``, with the update's precision where it is not
    float32."""
    return f"emfac {name}" + ("" if precision == "float32" else f" ({precision})")


def run_ours(seed: int, steps: int, eval_episodes: int, eval_seed: int,
             precision: str = "float32") -> dict:
    """``itd3_pendulum`` for ``steps`` environment steps on one thread, its update's matrix
    products in ``precision`` (``trainer.precision``), then the shared evaluation of its
    deterministic actor."""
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
            f"trainer.precision={precision}",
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
    return {"side": _ours("itd3_pendulum", precision), "seed": seed, "steps": steps, "wall_s": wall,
            "updates": summary["updates"], **ev}


def _run_peer_script(python: Path, script: str, *args) -> dict:
    """``benchmarks/<script>`` under the peer's ``python`` on one thread: the JSON object of
    its last output line, or an exit with the tail of its error output."""
    out = subprocess.run([str(python), str(ROOT / "benchmarks" / script), *map(str, args)],
                         check=False, capture_output=True, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    if out.returncode != 0:
        tail = "\n".join(out.stderr.strip().splitlines()[-20:])
        raise SystemExit(f"benchmarks/{script} failed ({out.returncode}):\n{tail}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_peer(python: Path, seed: int, steps: int, eval_episodes: int, eval_seed: int) -> dict:
    """Stable-Baselines3's TD3 in its own environment (``benchmarks/peer_sb3.py``)."""
    return _run_peer_script(python, "peer_sb3.py", "--seed", seed, "--steps", steps,
                            "--eval-episodes", eval_episodes, "--eval-seed", eval_seed)


# this trainer's navigation recipes beside BenchMARL's settings (benchmarks/peer_benchmarl.py):
# BenchMARL updates from its first collection on and its MADDPG has no action penalty; its
# evaluation, and ours, off (the shared one scores both), no checkpoints on the way
NAVIGATION_OVERRIDES = {
    "iddpg": ["trainer.learning_starts=1024"],
    "maddpg": ["trainer.learning_starts=1024", "algo.action_penalty=0"],
}
NAVIGATION_COMMON = ["trainer.num_threads=1", "trainer.progress=false",
                     "checkpoint.save_buffer=false", "checkpoint.every_frames=0",
                     "eval.every_frames=0", "eval.episodes=1", "eval.num_envs=1"]
# what the composed recipe must say for the two sides to be matched (peer_benchmarl.py)
NAVIGATION_MATCHED = {
    "env.task": "navigation", "env.n_defenders": 3, "env.num_envs": 32,
    "env.kwargs": {"max_steps": 100}, "trainer.frames_per_batch": 1024,
    "trainer.updates_per_batch": 64, "trainer.batch_size": 256, "trainer.buffer_size": 100_000,
    "trainer.init_random_frames": 4096, "trainer.learning_starts": 1024, "trainer.gamma": 0.99,
    "trainer.tau": 0.05, "trainer.actor_lr": 0.0005, "trainer.critic_lr": 0.001,
    "trainer.max_grad_norm": None, "algo.hidden": [128, 128], "algo.activation": "relu",
    "algo.share_params": True, "algo.exploration_noise": 0.1, "algo.loss": "ddpg",
    "algo.policy_delay": 1, "algo.action_penalty": 0.0, "algo.loss_function": "l2",
    "algo.init": "default", "algo.input_norm": False, "algo.mlp": "per_agent",
}


def navigation_config(algo: str, seed: int, frames: int, root: str,
                      precision: str = "float32"):
    """``<algo>_navigation`` with the overrides that match BenchMARL's settings, checked, and
    the update's matrix products in ``precision``."""
    from omegaconf import OmegaConf

    from emfac.recipes import compose

    cfg = compose(f"{algo}_navigation", [
        f"seed={seed}", f"trainer.total_frames={frames}", f"run.root={root}",
        *NAVIGATION_COMMON, *NAVIGATION_OVERRIDES[algo], f"trainer.precision={precision}"])
    for key, want in NAVIGATION_MATCHED.items():
        have = OmegaConf.select(cfg, key)
        have = OmegaConf.to_container(have) if OmegaConf.is_config(have) else have
        if have != want:
            raise SystemExit(f"{algo}_navigation: {key} is {have!r}, BenchMARL's side has "
                             f"{want!r} (benchmarks/peer_benchmarl.py)")
    return cfg


def run_ours_navigation(algo: str, seed: int, frames: int, eval_episodes: int,
                        eval_seed: int, precision: str = "float32") -> dict:
    """``<algo>_navigation`` for ``frames`` frames on one thread, then the shared VMAS
    evaluation of its deterministic actor."""
    import torch
    from tensordict import TensorDict

    from emfac.torchrl_envs import GROUP
    from emfac.trainer import start_run

    from .peer_eval import evaluate_vmas

    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = start_run(navigation_config(algo, seed, frames, tmp, precision))
        start = time.perf_counter()
        summary = trainer.train()
        wall = time.perf_counter() - start
        actor = trainer.actor
        # the actor acts in [-1, 1]; TorchRL's ActionScaling maps it onto VmasEnv's range
        space = trainer.env.base_env.full_action_spec[GROUP, "action"].space
        low, high = space.low.reshape(-1, 2)[0], space.high.reshape(-1, 2)[0]

        @torch.no_grad()
        def policy(obs):  # VmasEnv's layout: the agents' observations stacked, agent_0 first
            td = TensorDict({(GROUP, "observation"): torch.stack(obs, -2)}, [len(obs[0])])
            a = actor(td).get((GROUP, "action"))
            return list((low + (a + 1) / 2 * (high - low)).unbind(-2))

        ev = evaluate_vmas(policy, episodes=eval_episodes, seed=eval_seed,
                           max_steps=int(trainer.cfg.env.kwargs.max_steps))
    return {"side": _ours(f"{algo}_navigation", precision), "algo": algo, "seed": seed,
            "frames": summary["frames"], "wall_s": wall, "updates": summary["updates"], **ev}


def run_peer_navigation(python: Path, algo: str, seed: int, frames: int, eval_episodes: int,
                        eval_seed: int) -> dict:
    """BenchMARL's ``algo`` in its own environment (``benchmarks/peer_benchmarl.py``)."""
    return _run_peer_script(python, "peer_benchmarl.py", "--algo", algo, "--seed", seed,
                            "--frames", frames, "--eval-episodes", eval_episodes,
                            "--eval-seed", eval_seed)


GAME_COMMON = ["trainer.num_threads=1", "trainer.progress=false",
               "checkpoint.save_buffer=false", "checkpoint.every_frames=0",
               "eval.every_frames=0"]


def run_game(stock: bool, scale: int, seed: int, frames: int) -> dict:
    """``itd3_<scale>v<scale>`` (or its stock pipeline) for ``frames`` frames on one thread,
    then the recipe's own evaluation: the deterministic actor on the same seeded games
    (``eval.seed``) for both sides."""
    import torch

    from emfac.recipes import compose
    from emfac.trainer import start_run

    from .train_bench import stock_overrides

    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose(f"itd3_{scale}v{scale}", [
            f"seed={seed}", f"trainer.total_frames={frames}", f"run.root={tmp}",
            *GAME_COMMON, *(stock_overrides("itd3") if stock else [])])
        trainer = start_run(cfg)
        start = time.perf_counter()
        summary = trainer.train()
        wall = time.perf_counter() - start
    return {"side": "stock TorchRL pipeline" if stock else "emfac", "algo": "itd3",
            "scale": scale, "seed": seed, "frames": summary["frames"], "wall_s": wall,
            "updates": summary["updates"], "episodes": int(cfg.eval.episodes),
            "return_mean": summary["test_reward"],
            "return_std": summary.get("test_reward_std", float("nan")),
            "success_rate": summary["success_rate"]}


def _rates(r: dict, per: str, digits: int) -> dict:
    """The cells every peer table has: the counts, the wall time and the two rates."""
    return {per: r[per], "updates": r["updates"], "wall (s)": f"{r['wall_s']:.0f}",
            f"{per}/s": f"{r[per] / r['wall_s']:.{digits}f}",
            "updates/s": f"{r['updates'] / r['wall_s']:.1f}"}


def _return(r: dict, digits: int) -> str:
    return f"{r['return_mean']:.{digits}f} ± {r['return_std']:.{digits}f}"


def table_game(rows: list[dict]) -> str:
    from emfac.experiments.report import markdown_table

    success = f"success ({rows[0]['episodes'] if rows else 0} games)"
    text = markdown_table([{"scale": f"{r['scale']}v{r['scale']}", "side": r["side"],
                            "seed": r["seed"], **_rates(r, "frames", 0),
                            success: f"{r['success_rate']:.3f}", "return": _return(r, 2)}
                           for r in rows])
    lines = [text.rstrip("\n")]
    for scale in dict.fromkeys(r["scale"] for r in rows):
        ups = {side: sum(r["updates"] for r in rows if (r["scale"], r["side"]) == (scale, side))
               / sum(r["wall_s"] for r in rows if (r["scale"], r["side"]) == (scale, side))
               for side in ("emfac", "stock TorchRL pipeline")}
        lines.append(f"\n{scale}v{scale}: {ups['emfac'] / ups['stock TorchRL pipeline']:.2f}x "
                     "the stock pipeline's updates per second over the whole run.")
    return "\n".join(lines) + "\n"


def _label(r: dict) -> str:
    """The side, with its algorithm where the name does not say it."""
    return r["side"] if r["algo"] in r["side"] else f"{r['side']} {r['algo'].upper()}"


def table_navigation(rows: list[dict]) -> str:
    from emfac.experiments.report import markdown_table

    ret = f"return ({rows[0]['episodes'] if rows else 0} games, shared evaluation)"
    return markdown_table([{"side": _label(r), "seed": r["seed"], **_rates(r, "frames", 0),
                            ret: _return(r, 2)} for r in rows])


def table(rows: list[dict]) -> str:
    from emfac.experiments.report import markdown_table

    ret = f"return ({rows[0]['episodes'] if rows else 0} episodes, shared evaluation)"
    return markdown_table([{"side": r["side"], "seed": r["seed"], **_rates(r, "steps", 1),
                            ret: _return(r, 0)} for r in rows])


def write_docs(text: str, path: Path = ROOT / "docs" / "performance.md",
               name: str = "pendulum_sb3") -> None:
    """``text`` as the body of the ``<!-- peers:<name> -->`` block of ``path``; the other
    blocks stay as they are."""
    from emfac.experiments.store_reading import fill_blocks

    doc = path.read_text()
    if f"<!-- peers:{name} -->" not in doc:
        raise SystemExit(f"{path} has no <!-- peers:{name} --> block")
    path.write_text(fill_blocks(doc, {name: text}, prefix="peers", keep_others=True))


def _identity(r: dict) -> tuple:
    return tuple(r.get(k) for k in ("side", "algo", "scale", "seed"))


def _settings(r: dict) -> tuple:
    return tuple(r.get(k) for k in ("frames", "steps", "episodes"))


def _record_file(case: str, records: Path | None) -> tuple[Path, list[dict]]:
    """``results/peers/<case>.json`` (or under ``records``) and the rows it holds."""
    path = (records or RECORDS_DIR) / f"{case}.json"
    return path, json.loads(path.read_text()) if path.exists() else []


def record(case: str, row: dict, records: Path | None = None) -> None:
    """Keep ``row`` (with the load average at its end) in ``results/peers/<case>.json``, in
    place of a row of the same side, algorithm, scale and seed run with the same settings."""
    from emfac.run_files import atomic_write

    path, rows = _record_file(case, records)
    row = {**row, "load1": round(os.getloadavg()[0], 2)}
    rows = [r for r in rows if (_identity(r), _settings(r)) != (_identity(row), _settings(row))]
    path.parent.mkdir(parents=True, exist_ok=True)
    # a run killed while writing leaves the record as it was
    atomic_write(path, json.dumps(rows + [row], indent=1) + "\n")


def recorded(case: str, like: dict, records: Path | None = None) -> list[dict]:
    """The case's recorded rows with ``like``'s settings, by scale and seed (the sides of one
    seed in the order they ran)."""
    _, rows = _record_file(case, records)
    rows = [r for r in rows if _settings(r) == _settings(like)]
    return sorted(rows, key=lambda r: (r.get("scale") or 0, r["seed"]))


def _note(command: str, rows: list[dict]) -> str:
    loads = [r["load1"] for r in rows if "load1" in r] or [os.getloadavg()[0]]
    load = (f"{min(loads):.1f}" if max(loads) - min(loads) < 0.05
            else f"{min(loads):.1f}-{max(loads):.1f}")
    return (f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load "
            f"average {load} at the end of each side; command: `{command}`.\n")


def _seeds(rows: list[dict]) -> str:
    return " ".join(str(s) for s in sorted({r["seed"] for r in rows}))


def _precisions(rows: list[dict]) -> str:
    """The ``--precisions`` argument that the rows' sides need, or nothing for float32 alone."""
    have = [p for p in PRECISIONS if any(r["side"].endswith(f"({p})") for r in rows)]
    return f" --precisions float32 {' '.join(have)}" if have else ""


def in_turn(sides: list, k: int) -> list:
    """``sides`` in order for the ``k``-th repetition, reversed for every other one: neither
    side always runs first on a machine whose load drifts."""
    return sides if k % 2 == 0 else sides[::-1]


def _publish(text: str, note: str, name: str, a) -> None:
    """Print a case's table and its note; with ``--write-docs`` also into its docs block."""
    print(text + note)
    if a.write_docs:
        write_docs(text + note, name=name)


def case_pendulum_sb3(a) -> list[dict]:
    python = peer_python("sb3")
    if isinstance(python, str):
        print(f"skipping pendulum_sb3: {python}")
        return []
    episodes = a.eval_episodes or 20
    rows = []
    for i, seed in enumerate(a.seeds):
        sides = [*((run_ours, (), {"precision": p}) for p in a.precisions),
                 (run_peer, (python,), {})]
        for fn, head, kw in in_turn(sides, i):
            rows.append(fn(*head, seed, a.steps, episodes, a.eval_seed, **kw))
            r = rows[-1]
            record("pendulum_sb3", r)
            print(f"{r['side']}, seed {seed}: {r['wall_s']:.0f} s, "
                  f"{r['steps'] / r['wall_s']:.1f} steps/s, return {r['return_mean']:.1f}")
    rows = recorded("pendulum_sb3", rows[-1]) if rows else rows
    text = table(rows)
    note = _note(f"python -m benchmarks.peers --seeds {_seeds(rows)} --steps {a.steps}"
                 f"{_precisions(rows)}", rows)
    _publish(text, note, "pendulum_sb3", a)
    return rows


def case_navigation_benchmarl(a) -> list[dict]:
    python = peer_python("benchmarl")
    if isinstance(python, str):
        print(f"skipping navigation_benchmarl: {python}")
        return []
    episodes = a.eval_episodes or 100
    rows = []
    for i, seed in enumerate(a.seeds):
        for j, algo in enumerate(a.algos):
            sides = [*((run_ours_navigation, (), {"precision": p}) for p in a.precisions),
                     (run_peer_navigation, (python,), {})]
            for fn, head, kw in in_turn(sides, i + j):
                rows.append(fn(*head, algo, seed, a.frames, episodes, a.eval_seed, **kw))
                r = rows[-1]
                record("navigation_benchmarl", r)
                print(f"{_label(r)}, seed {seed}: {r['wall_s']:.0f} s, "
                      f"{r['frames'] / r['wall_s']:.0f} frames/s, "
                      f"{r['updates'] / r['wall_s']:.1f} updates/s, "
                      f"return {r['return_mean']:.2f}", flush=True)
    rows = recorded("navigation_benchmarl", rows[-1]) if rows else rows
    games = {round(r["obs_checksum"], 6) for r in rows if "obs_checksum" in r}
    algos = [x for x in NAVIGATION_OVERRIDES if any(r["algo"] == x for r in rows)]
    text = table_navigation(rows)
    note = _note(f"python -m benchmarks.peers --cases navigation_benchmarl --algos "
                 f"{' '.join(algos)} --seeds {_seeds(rows)} --frames {a.frames}"
                 f"{_precisions(rows)}", rows)
    if len(games) > 1:
        note += "\nThe sides did not play the same evaluation games (first observations differ).\n"
    _publish(text, note, "navigation_benchmarl", a)
    return rows


def case_game_stock(a) -> list[dict]:
    """ITD3 on this game against the same recipe on the stock TorchRL pipeline, both in this
    environment (no side venv: the peer is TorchRL itself)."""
    rows = []
    for scale in a.scales:
        for i, seed in enumerate(a.seeds):
            for stock in in_turn([False, True], i):
                rows.append(run_game(stock, scale, seed, a.game_frames))
                r = rows[-1]
                record("game_stock", r)
                print(f"{r['side']} {scale}v{scale}, seed {seed}: {r['wall_s']:.0f} s, "
                      f"{r['updates'] / r['wall_s']:.1f} updates/s, success "
                      f"{r['success_rate']:.3f}", flush=True)
    rows = recorded("game_stock", rows[-1]) if rows else rows
    scales = " ".join(str(s) for s in sorted({r["scale"] for r in rows}))
    text = table_game(rows)
    note = _note(f"python -m benchmarks.peers --cases game_stock --scales {scales} --seeds "
                 f"{_seeds(rows)} --game-frames {a.game_frames}", rows)
    _publish(text, note, "game_stock", a)
    return rows


CASES = {"pendulum_sb3": case_pendulum_sb3, "navigation_benchmarl": case_navigation_benchmarl,
         "game_stock": case_game_stock}


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(prog="python -m benchmarks.peers", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", nargs="+", choices=list(CASES), default=["pendulum_sb3"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--steps", type=int, default=20000, help="pendulum_sb3: environment steps")
    p.add_argument("--frames", type=int, default=300_000,
                   help="navigation_benchmarl: frames (32 games x steps)")
    p.add_argument("--scales", type=int, nargs="+", default=[5, 20],
                   help="game_stock: defenders per side")
    p.add_argument("--game-frames", type=int, default=98_304,
                   help="game_stock: frames per run (the first 20 480 are random actions)")
    p.add_argument("--algos", nargs="+", choices=list(NAVIGATION_OVERRIDES),
                   default=list(NAVIGATION_OVERRIDES), help="navigation_benchmarl's algorithms")
    p.add_argument("--eval-episodes", type=int, default=None,
                   help="episodes of the shared evaluation (pendulum_sb3: 20, "
                        "navigation_benchmarl: 100)")
    p.add_argument("--eval-seed", type=int, default=100_000)
    p.add_argument("--precisions", nargs="+", choices=PRECISIONS, default=["float32"],
                   help="pendulum_sb3, navigation_benchmarl: this trainer's side once per "
                        "precision of its update (trainer.precision)")
    p.add_argument("--write-docs", action="store_true")
    a = p.parse_args(argv)
    os.environ["OMP_NUM_THREADS"] = "1"  # this side's, where torch is not loaded yet
    rows = []
    for case in a.cases:
        rows += CASES[case](a)
    return rows


if __name__ == "__main__":
    main()
