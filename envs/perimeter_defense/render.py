"""A 3D picture of one rollout: ``python -m perimeter_defense.render [--n 5] [--out PATH]``.

Defenders (blue, one line each, a cross where one intercepts) against attackers (red, a
triangle where one breaches), the hemisphere as a wireframe, with a legend and equal axes.
The defenders are scripted (the paper's rule-based baseline). The PNG goes to
``reports/figures/rollout_<n>v<n>.png`` unless ``--out`` says otherwise; ``--html FILE`` writes
the interactive replay of :mod:`perimeter_defense.replay_html` instead.
"""

from __future__ import annotations

import argparse
import os
import tempfile

import numpy as np
import torch

from .env import GROUP, PerimeterDefenseEnv
from .policies import RuleBasedPolicy


def record_rollout(env: PerimeterDefenseEnv, policy, max_steps: int | None = None) -> dict:
    """Positions of every step of the first episode of env index 0 (batch_size must be ())."""
    td = env.reset()
    frames = [env.positions()]
    for _ in range(max_steps or env.cfg.max_steps):
        td = policy(td)
        td = env.step(td)["next"]
        frames.append(env.positions())
        if td["done"].all():
            break
    return {
        "defenders": torch.stack([f["defenders"] for f in frames]).cpu().numpy(),
        "attackers": torch.stack([f["attackers"] for f in frames]).cpu().numpy(),
        "attackers_alive": torch.stack([f["attackers_alive"] for f in frames]).cpu().numpy(),
        "intercepted": td[GROUP, "intercepted"].squeeze(-1).cpu().numpy(),
        "success_rate": float(td["success_rate"]),
        "collision_rate": float(td["collision_rate"]),
    }


def plot_trajectories(ax, traj: dict, radius: float = 1.0, title: str | None = None,
                      legend: bool = True) -> None:
    """Draw a recorded rollout on a matplotlib 3D axis, with equal axes (and a legend)."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 36), np.linspace(0, np.pi / 2, 10))
    ax.plot_wireframe(radius * np.cos(u) * np.cos(v), radius * np.sin(u) * np.cos(v),
                      radius * np.sin(v), color="0.8", linewidth=0.4, label="perimeter")
    d, a, alive = traj["defenders"], traj["attackers"], traj["attackers_alive"]
    labelled = set()

    def label(name):  # one legend entry per kind
        if name in labelled:
            return None
        labelled.add(name)
        return name

    for i in range(d.shape[1]):
        ax.plot(d[:, i, 0], d[:, i, 1], d[:, i, 2], color="tab:blue", linewidth=1.2,
                label=label("defenders"))
        ax.scatter(*d[0, i], color="tab:blue", s=10)
        if traj["intercepted"][i]:
            ax.scatter(*d[-1, i], color="black", marker="x", s=40, label=label("capture"))
    for j in range(a.shape[1]):
        end = int(alive[:, j].argmin()) if not alive[-1, j] else len(alive) - 1
        ax.plot(a[: end + 1, j, 0], a[: end + 1, j, 1], a[: end + 1, j, 2], color="tab:red",
                linewidth=1.2, linestyle="--", label=label("attackers"))
        ax.scatter(*a[0, j], color="tab:red", s=10)
        if np.linalg.norm(a[end, j]) < radius * 1.05:
            ax.scatter(*a[end, j], color="tab:red", marker="^", s=40, label=label("breach"))
    ax.set_xlabel("x / R")
    ax.set_ylabel("y / R")
    ax.set_zlabel("z / R")
    # equal axes: the same length per unit on x, y and z
    both = np.concatenate([d.reshape(-1, 3), a.reshape(-1, 3)])
    extent = max(float(np.abs(both[:, :2]).max()), radius) * 1.05
    ztop = max(float(both[:, 2].max()), radius) * 1.05
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_zlim(0, ztop)
    ax.set_box_aspect((2 * extent, 2 * extent, ztop))
    if legend:
        ax.legend(loc="upper left", fontsize=7)
    if title:
        ax.set_title(title, fontsize=9)


def save_figure(fig, path: str) -> None:
    """Write atomically: a killed run never leaves half a PNG."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=os.path.dirname(os.path.abspath(path)))
    os.close(fd)
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a figure is for everyone
    os.replace(tmp, path)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=5, help="defenders (and attackers)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None,
                        help="the PNG (default reports/figures/rollout_<n>v<n>.png)")
    parser.add_argument("--html", metavar="FILE", default=None,
                        help="write the interactive 3D replay (one offline HTML file) instead")
    args = parser.parse_args(argv)
    if args.html:
        from .replay_html import episode_title, record_episode, write_html

        env = PerimeterDefenseEnv(args.n, seed=args.seed)
        ep = record_episode(env, RuleBasedPolicy(env))
        write_html(ep, args.html, episode_title(ep, f"rule-based, seed {args.seed}"))
        print(f"wrote {args.html}")
        return
    out = args.out or os.path.join("reports", "figures", f"rollout_{args.n}v{args.n}.png")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = PerimeterDefenseEnv(args.n, seed=args.seed)
    traj = record_rollout(env, RuleBasedPolicy(env))
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    plot_trajectories(ax, traj, env.cfg.radius,
                      f"rule-based, {args.n}v{args.n}, seed {args.seed}: success "
                      f"{traj['success_rate']:.0%}, collisions {traj['collision_rate']:.1%}")
    save_figure(fig, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
