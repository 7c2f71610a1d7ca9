"""Section V-B's looks inside a trained EMFAC: high-level actions, attention, trajectories.

Each trains one EMFAC run in-process (or reloads it from ``<out>/run-*/`` when it finished
before), then plays the deterministic policy and looks at its modules.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from .learning import BUDGETS
from .registry import ExperimentError, experiment
from .report import markdown_table, pyplot, save_png, write_csv, write_markdown

GROUP = "defenders"


def trained(cfg, out: Path, recipe: str, extra=(), name="run"):
    """A trained Trainer for ``recipe`` under this experiment's budget (cached in out/name)."""
    from emfac.recipes import compose
    from emfac.run_files import atomic_write
    from emfac.trainer import Trainer

    b = BUDGETS[cfg.budget]
    overrides = [*b["overrides"], f"trainer.total_frames={b['frames']}", f"seed={cfg.seed}",
                 "trainer.progress=false", *extra]
    run_dir = out / name
    rcfg = compose(recipe, overrides)
    trainer = Trainer(rcfg, run_dir)
    if (run_dir / "summary.json").exists() and (run_dir / "checkpoints" / "last.pt").exists():
        trainer.load_checkpoint()
        trainer.summary = json.loads((run_dir / "summary.json").read_text())
    elif not cfg.train:
        raise ExperimentError(f"train=false, and {run_dir} holds no finished run of {recipe}")
    else:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write(run_dir / "config.yaml", OmegaConf.to_yaml(rcfg))
        trainer.summary = trainer.train()
    return trainer


def components(trainer):
    """The EMFAC learner's representation modules (E_a, D_s, f_att, D_R)."""
    emf = getattr(trainer.learner, "components", None)
    if emf is None:
        raise RuntimeError(f"{trainer.cfg.recipe} has no EMFAC components")
    return emf


@torch.no_grad()
def play(trainer, episodes: int, seed: int, steps: int | None = None, **env_kwargs):
    """Deterministic rollouts of the trained actor: a list of per-step tensordicts (batched)."""
    from perimeter_defense import PerimeterDefenseEnv

    kw = dict(OmegaConf.to_container(trainer.cfg.env.kwargs, resolve=True))
    kw.update(env_kwargs)
    n = int(trainer.cfg.env.n_defenders)
    env = PerimeterDefenseEnv(n, trainer.cfg.env.n_attackers, batch_size=(episodes,), seed=seed,
                              **kw)
    td = env.reset()
    frames = []
    for _ in range(steps or env.cfg.max_steps):
        td = trainer.actor(td)
        frames.append(td.clone())
        td = env.step(td)["next"]
        if td["done"].all():
            break
    return env, frames


@experiment("high_level_actions", {"types": [2, 14], "high_action_dim": 2, "episodes": 5})
def high_level_actions(cfg, out: Path) -> None:
    """5v5 with two dynamics types, high-level dim 2: raw vs high-level action scatter."""
    types = list(cfg.types)
    per_agent = [types[i % len(types)] for i in range(5)]
    trainer = trained(cfg, out, "emfac_5v5", [
        f"env.kwargs.dynamics_types={per_agent}",
        f"algo.emfac.high_action_dim={int(cfg.high_action_dim)}"])
    emf = components(trainer)
    _, frames = play(trainer, int(cfg.episodes), seed=int(cfg.seed) + 17)
    live = torch.cat([~f[GROUP, "done"].squeeze(-1).flatten() for f in frames])
    raw = torch.cat([f[GROUP, "action"].reshape(-1, 2) for f in frames])[live]
    ty = torch.cat([f[GROUP, "dynamics_type"].flatten() for f in frames])[live]
    with torch.no_grad():
        high = emf.encoder.encode(raw, ty)
    raw_var, high_var = raw.var(0).tolist(), high.var(0).tolist()
    raw_eta, high_eta = type_share(raw, ty), type_share(high, ty)
    rows = [{"type": int(t), **{f"raw_{k}": float(v) for k, v in enumerate(r)},
             **{f"high_{k}": float(v) for k, v in enumerate(h)}} for t, r, h in zip(ty, raw, high)]
    write_csv(out / "actions.csv", rows)
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for t in types:
        m = ty == t
        axes[0].scatter(raw[m, 0], raw[m, 1], s=4, label=f"type {t}")
        axes[1].scatter(high[m, 0], high[m, 1 % high.shape[1]], s=4, label=f"type {t}")
    axes[0].set_title(f"raw actions, variances {raw_var[0]:.2f}, {raw_var[1]:.2f}", fontsize=9)
    axes[1].set_title("high-level actions, variances " + ", ".join(f"{v:.2f}" for v in high_var),
                      fontsize=9)
    axes[0].legend(fontsize=7)
    save_png(fig, out / "high_level_actions.png")
    table = [{"space": "raw", **{f"var_{k}": v for k, v in enumerate(raw_var)},
              "type_share": raw_eta},
             {"space": "high-level", **{f"var_{k}": v for k, v in enumerate(high_var)},
              "type_share": high_eta}]
    write_markdown(out / "summary.md", f"""# High-level actions (5v5, types {types})

`emfac experiment high_level_actions budget={cfg.budget}`; {len(raw)} live defender-steps of
{cfg.episodes} deterministic episodes of the trained EMFAC. The paper reports raw variances 0.46
and 3.59 against high-level 0.11 and 0.07 (its raw actions are not bounded to [-1, 1] as ours).
Variances in two spaces compare only up to E_a's scale, which no loss fixes; `type_share` is
scale-free: the share of the variance that the dynamics type explains (between-type sum of
squares over the total). The paper's claim that E_a reduces the heterogeneity reads as a
smaller type share in the high-level space.

{markdown_table(table)}
![actions](high_level_actions.png)
""")


def type_share(x: torch.Tensor, types: torch.Tensor) -> float:
    """Between-type sum of squares over the total, summed over the dims of ``x`` ``(N, d)``:
    0 when every type has the same mean, 1 when each type is a single point."""
    total = ((x - x.mean(0)) ** 2).sum()
    between = sum(int((types == t).sum()) * ((x[types == t].mean(0) - x.mean(0)) ** 2).sum()
                  for t in types.unique())
    return float(between / total) if total > 0 else 0.0


def _square(weights_row: torch.Tensor, n: int) -> torch.Tensor:
    """(n, n-1) others-in-index-order weights -> (n, n) with a zero diagonal."""
    m = torch.zeros(n, n)
    for i in range(n):
        m[i, [j for j in range(n) if j != i]] = weights_row[i]
    return m


@experiment("attention", {"attention_rate": 0.6, "step": 20, "episodes": 16})
def attention(cfg, out: Path) -> None:
    """5v5, k = 0.6: attention matrix beside distance and breach-direction similarity."""
    trainer = trained(cfg, out, "emfac_5v5", [f"algo.emfac.attention_rate={cfg.attention_rate}"])
    emf = components(trainer)
    env, frames = play(trainer, int(cfg.episodes), seed=int(cfg.seed) + 29)
    n = env.n_defenders
    corr_d, corr_c, mats = [], [], None
    for k, f in enumerate(frames):
        obs = f[GROUP, "observation"]
        w = emf.topk_weights(obs)  # (E, n, n-1)
        pos = obs[..., 0:3]
        to_b = f[GROUP, "breach_point"] - pos
        rel = pos.unsqueeze(-3) - pos.unsqueeze(-2)  # (E, n, n, 3): i -> j
        dist = rel.norm(dim=-1)
        cos = torch.nn.functional.cosine_similarity(rel, to_b.unsqueeze(-2), dim=-1)
        live = ~f[GROUP, "done"].squeeze(-1)
        for e in range(obs.shape[0]):
            if live[e].sum() < n:
                continue
            W = _square(w[e], n)
            off = ~torch.eye(n, dtype=torch.bool)
            corr_d.append(float(np.corrcoef(W[off], -dist[e][off])[0, 1]))
            corr_c.append(float(np.corrcoef(W[off], cos[e][off])[0, 1]))
            if mats is None and k >= int(cfg.step):
                mats = (W, dist[e], cos[e])
    if mats is None:  # short episodes: take the last full state seen
        f = frames[-1]
        obs = f[GROUP, "observation"]
        pos = obs[0, :, 0:3]
        rel = pos.unsqueeze(0) - pos.unsqueeze(1)
        mats = (_square(emf.topk_weights(obs)[0], n), rel.norm(dim=-1),
                torch.nn.functional.cosine_similarity(
                    rel, (f[GROUP, "breach_point"][0] - pos).unsqueeze(1), dim=-1))
    W, Dm, C = mats
    write_csv(out / "matrices.csv", [{"i": i, "j": j, "attention": float(W[i, j]),
                                      "distance": float(Dm[i, j]), "cosine": float(C[i, j])}
                                     for i in range(n) for j in range(n)])
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    for ax, (m, title) in zip(axes, ((W, "attention w'"), (Dm, "distance"),
                                     (C, "cos(breach direction, bearing)"))):
        im = ax.imshow(m.numpy(), cmap="viridis")
        ax.set_title(title, fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    save_png(fig, out / "attention.png")
    nan = float("nan")
    cd = float(np.nanmean(corr_d)) if corr_d else nan
    cc = float(np.nanmean(corr_c)) if corr_c else nan
    write_markdown(out / "summary.md", f"""# Attention (5v5, k = {cfg.attention_rate})

`emfac experiment attention budget={cfg.budget}`. Over {len(corr_d)} states with every defender
live, the mean Pearson correlation of the attention weight w'_ij with closeness (-d_ij) is
{cd:.3f} and with the cosine between i's breach direction and its bearing to j is {cc:.3f}.
The paper reads its matrices as attention going to closer agents and to agents along the
breach direction; positive correlations agree with it, values near 0 do not.

![attention](attention.png)
""")


@experiment("trajectories", {"scales": [5, 10]})
def trajectories(cfg, out: Path) -> None:
    """Learnt EMFAC trajectories at 5v5 and 10v10 in 3D with the hemisphere."""
    from perimeter_defense import PerimeterDefenseEnv
    from perimeter_defense.render import plot_trajectories, record_rollout

    plt = pyplot()
    scales = list(cfg.scales)
    fig = plt.figure(figsize=(5.5 * len(scales), 5))
    rows = []
    for k, n in enumerate(scales):
        trainer = trained(cfg, out, f"emfac_{n}v{n}", name=f"run-{n}v{n}")
        kw = dict(OmegaConf.to_container(trainer.cfg.env.kwargs, resolve=True))
        env = PerimeterDefenseEnv(n, seed=int(cfg.seed) + 101, **kw)
        with torch.no_grad():
            traj = record_rollout(env, trainer.actor)
        ax = fig.add_subplot(1, len(scales), k + 1, projection="3d")
        plot_trajectories(ax, traj, env.cfg.radius,
                          f"EMFAC {n}v{n}: success {traj['success_rate']:.0%}, "
                          f"collisions {traj['collision_rate']:.1%}")
        rows.append({"scale": n, "success_rate": traj["success_rate"],
                     "collision_rate": traj["collision_rate"], "steps": len(traj["defenders"])})
    save_png(fig, out / "trajectories.png")
    write_csv(out / "trajectories.csv", rows)
    write_markdown(out / "summary.md", f"""# Trajectories

`emfac experiment trajectories budget={cfg.budget}`: one deterministic episode of the trained
EMFAC per scale (defenders blue, attackers red dashed; x: interception, triangle: breach).

{markdown_table(rows)}
![trajectories](trajectories.png)
""")
