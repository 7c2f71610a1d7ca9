"""``emfac export`` and ``emfac replay``: a trained run out of PyTorch, and one episode of it as
an interactive page (docs/deployment.md).

    emfac export <run-dir> [--format onnx|torchscript] [--out DIR] [--check N]
    emfac replay <run-dir> [--episode K] [--out replay.html]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def add_parsers(subparsers) -> None:
    x = subparsers.add_parser("export", help="one ONNX/TorchScript file per defender + policy.json")
    x.add_argument("run_dir")
    x.add_argument("--format", choices=["onnx", "torchscript"], default="onnx")
    x.add_argument("--out", default=None, help="folder (default <run-dir>/export/<format>)")
    x.add_argument("--check", type=int, default=10_000, metavar="N",
                   help="parity check over N rollout observations per defender (0: none)")
    x.set_defaults(func=cmd_export)
    r = subparsers.add_parser("replay", help="one episode as an offline interactive 3D page")
    r.add_argument("run_dir")
    r.add_argument("--episode", type=int, default=0, metavar="K",
                   help="the K-th episode (from 0) of the evaluation seed")
    r.add_argument("--out", default="replay.html")
    r.set_defaults(func=cmd_replay)


def cmd_export(args) -> int:
    from emfac.export import export_run

    spec = export_run(Path(args.run_dir), args.format, args.out, check=args.check)
    out = Path(args.out) if args.out else Path(args.run_dir) / "export" / args.format
    print(json.dumps({"out": str(out), "files": [f["file"] for f in spec["files"]],
                      "recipe": spec["recipe"], "frames": spec["frames"],
                      "parity": spec.get("parity")}, indent=2))
    return 0


def cmd_replay(args) -> int:
    from omegaconf import OmegaConf
    from perimeter_defense.replay_html import episode_title, record_episode, write_html
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from emfac.envs import env_class
    from emfac.export import load_run
    from emfac.recipes import RecipeError

    if args.episode < 0:
        raise RecipeError(f"replay: --episode must be >= 0, got {args.episode}")
    from emfac.extras import require

    require("plotly", "emfac replay")
    cfg, actor, _, ckpt = load_run(Path(args.run_dir))
    kwargs = OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    env = env_class()(cfg.env.n_defenders, n_attackers=cfg.env.n_attackers, batch_size=(),
                      seed=int(cfg.eval.seed), **kwargs)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        ep = record_episode(env, actor, skip_episodes=args.episode)
    who = f"{cfg.recipe} ({ckpt['frames']} frames), episode {args.episode}"
    write_html(ep, args.out, episode_title(ep, who))
    print(f"wrote {args.out}", file=sys.stderr)
    return 0
