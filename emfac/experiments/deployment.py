"""The paper's real-world 2v2 check, in simulation: exported policies under flight faults.

``emfac experiment deployment`` trains (or reuses from the job store) the algorithm's runs at
2v2 and 5v5, exports each with ``emfac export`` to ONNX, and plays the files through ONNX
Runtime, not torch: one session per defender, each fed only its own observation, as onboard.
Every condition is played on the same games (the run's evaluation seed; the faults draw from
a generator of their own): nominal, then each fault of docs/environment.md ("Faults") alone,
then all together. Outcomes are the environment's own episode metrics at each game's first
``done``; the table gives their mean over the episodes, then mean and spread over the seeds.
Episodes are capped at ``max_steps`` (default: the game's, whatever cap the run trained with;
the policy does not observe time). With ``reference=true`` the scripted rule-based defence is
played on the same games under the same faults, as a yardstick for what each fault costs a
competent controller (it reads the true breach point besides its faulty observation).
"""

from __future__ import annotations

import statistics
from pathlib import Path

import numpy as np

from .learning import _run, job, missing_note
from .registry import ExperimentError, experiment
from .report import markdown_table, pyplot, save_png, write_csv, write_markdown

# what each budget plays: scales, training seeds (the runs of the learning experiments'
# budget of the same name, shared through the job store), episodes per condition
BUDGETS = {
    "smoke": {"scales": [2, 5], "seeds": [0], "episodes": 4},
    "local": {"scales": [2, 5], "seeds": [0, 1, 2], "episodes": 200},
    "paper": {"scales": [2, 5], "seeds": [0, 1, 2, 3, 4], "episodes": 1000},
}
PAPER_REAL_WORLD = {"success": 98.78, "success_std": 2.90, "collision": 0.22,
                    "collision_std": 0.39}  # EMFAC, 2v2, Crazyflies (the paper's table)
DEFAULTS = {
    "algo": "emfac", "scales": None, "seeds": None, "episodes": None,
    "noise_position": 0.02, "noise_angle_deg": 2.0, "latencies": [1, 3],
    "tau_scale": 2.0, "wind_scale": 2.0, "gust_speed": 0.16, "gust_rate": 0.5,
    "gust_duration": 1.0, "drop_rate": 0.2, "loss_step": 30, "max_steps": None,
    "reference": True,
}


def conditions(cfg) -> list[tuple[str, dict]]:
    """(name, GameConfig fields) of every condition, nominal first and all together last."""
    from perimeter_defense import GameConfig

    wind = GameConfig().wind_reference_speed * float(cfg.wind_scale)
    noise = {"obs_noise_position": float(cfg.noise_position),
             "obs_noise_angle_deg": float(cfg.noise_angle_deg)}
    out = [("nominal", {}),
           (f"noise {cfg.noise_position:g} R, {cfg.noise_angle_deg:g} deg", noise)]
    out += [(f"latency {k} step{'s' if k > 1 else ''}", {"obs_latency": int(k)})
            for k in cfg.latencies]
    gusts = {"wind_reference_speed": wind, "wind_gust_speed": float(cfg.gust_speed),
             "wind_gust_rate": float(cfg.gust_rate),
             "wind_gust_duration": float(cfg.gust_duration)}
    out += [
        (f"actuator lag (tau x{cfg.tau_scale:g})", {"actuator_tau_scale": float(cfg.tau_scale)}),
        (f"wind x{cfg.wind_scale:g} + gusts", gusts),
        (f"dropped steps ({cfg.drop_rate:.0%})", {"action_drop_rate": float(cfg.drop_rate)}),
        (f"defender lost at step {cfg.loss_step}", {"defender_loss_step": int(cfg.loss_step)}),
    ]
    everything = {**noise, "obs_latency": int(max(cfg.latencies)),
                  "actuator_tau_scale": float(cfg.tau_scale), **gusts,
                  "action_drop_rate": float(cfg.drop_rate),
                  "defender_loss_step": int(cfg.loss_step)}
    out.append(("all together", everything))
    return out


def play(policy, run_cfg, faults: dict, episodes: int, seed: int,
         max_steps: int | None = None) -> dict:
    """Play ``episodes`` games of the run's environment with ``faults`` added, every defender
    driven by its exported file through ``policy.act(k, own observation)``;
    ``policy="rule_based"`` plays the scripted defence instead."""
    import torch
    from omegaconf import OmegaConf
    from perimeter_defense import GameConfig, RuleBasedPolicy

    from emfac.envs import env_class

    kwargs = {**OmegaConf.to_container(run_cfg.env.kwargs, resolve=True), **faults}
    kwargs["max_steps"] = int(max_steps or GameConfig().max_steps)
    env = env_class()(int(run_cfg.env.n_defenders), n_attackers=run_cfg.env.n_attackers,
                      batch_size=(episodes,), seed=seed, **kwargs)
    n = env.n_defenders
    scripted = RuleBasedPolicy(env) if policy == "rule_based" else None
    td = env.reset()
    keys = ("success_rate", "collision_rate", "breaches", "episode_reward")
    final = {k: torch.full((episodes,), float("nan")) for k in keys}
    finished = torch.zeros(episodes, dtype=torch.bool)
    with torch.no_grad():
        for _ in range(kwargs["max_steps"] + 1):
            if scripted is not None:
                td = scripted(td)
            else:
                obs = td.get(("defenders", "observation")).numpy()
                act = np.stack([policy.act(k, obs[:, k]) for k in range(n)], 1)
                td.set(("defenders", "action"), torch.from_numpy(act))
            nxt = env.step(td)["next"]
            new = nxt["done"].reshape(episodes) & ~finished
            for k in keys:
                final[k][new] = nxt[k].reshape(episodes)[new]
            finished |= new
            if finished.all():
                break
            td = nxt
    if not finished.all():
        raise RuntimeError(f"deployment: {int((~finished).sum())} games did not end")
    return {k: float(v.double().mean()) for k, v in final.items()}


@experiment("deployment", DEFAULTS)
def deployment(cfg, out: Path) -> None:
    """Exported policies (ONNX Runtime, one session per defender) under flight faults."""
    from emfac.export import ExportedPolicy, export_run

    b = BUDGETS[cfg.budget]
    scales = list(cfg.scales or b["scales"])
    seeds = list(cfg.seeds or b["seeds"])
    episodes = int(cfg.episodes or b["episodes"])
    algo = str(cfg.algo)
    jobs = [job(algo, s, seed, cfg.budget) for s in scales for seed in seeds]
    results, missing = _run(cfg, jobs, out)
    if not results:
        raise ExperimentError(f"train=false, and the job store {cfg.jobs} holds none of "
                              f"{', '.join(missing)}")
    by_key = {j.key: j for j in jobs}
    conds = conditions(cfg)
    rows = []
    for res in results:
        j = by_key[res["key"]]
        run_dir = Path(res["run_dir"])
        if not run_dir.is_absolute():  # stored relative to the job store
            run_dir = Path(cfg.jobs) / run_dir
        folder = out / "policies" / j.key
        spec = export_run(run_dir, "onnx", folder, check=2000)
        policy = ExportedPolicy(folder, "onnx")
        from emfac.recipes import load_run_config

        run_cfg = load_run_config(run_dir)
        for name, faults in conds:
            m = play(policy, run_cfg, faults, episodes, seed=int(run_cfg.eval.seed),
                     max_steps=cfg.max_steps)
            rows.append({"policy": algo, "scale": f"{j.tags['scale']}v{j.tags['scale']}",
                         "seed": j.tags["seed"], "condition": name, "episodes": episodes,
                         "frames": spec["frames"],
                         "parity_max_abs_diff": spec["parity"]["max_abs_diff"], **m})
    policies = [algo]
    if cfg.reference:
        from emfac.recipes import compose

        policies.append("rule_based")
        for s in scales:
            ref_cfg = compose(f"rule_based_{s}v{s}")
            for name, faults in conds:
                m = play("rule_based", ref_cfg, faults, episodes, seed=int(ref_cfg.eval.seed),
                         max_steps=cfg.max_steps)
                rows.append({"policy": "rule_based", "scale": f"{s}v{s}", "seed": "-",
                             "condition": name, "episodes": episodes, "frames": 0,
                             "parity_max_abs_diff": float("nan"), **m})
    write_csv(out / "deployment_runs.csv", rows)
    table = _aggregate(rows, [c for c, _ in conds], scales, policies)
    write_csv(out / "deployment.csv", table)
    _plot(table, [c for c, _ in conds], scales, out / "deployment.png", policies)
    frames = sorted({r["frames"] for r in rows if r["policy"] == algo})
    cols = ["policy", "condition", "scale", "seeds", "success_%", "success_std", "collision_%",
            "collision_std", "breaches", "breaches_std"]
    fault_lines = "\n".join(f"- {name}: `{faults}`" for name, faults in conds[1:])
    paper = PAPER_REAL_WORLD
    parity = max(r["parity_max_abs_diff"] for r in rows if r["policy"] == algo)
    yardstick = ("The scripted rule-based defence (no training; it also reads the true breach "
                 "point) is played on the same games under the same faults as a yardstick."
                 if cfg.reference else "")
    header = (
        f"`emfac experiment deployment budget={cfg.budget}`: {algo} at "
        f"{', '.join(f'{s}v{s}' for s in scales)}, training seeds {seeds} "
        f"({', '.join(str(f) for f in frames)} frames), {episodes} episodes per condition and "
        f"seed, on the same games in every condition (the run's evaluation seed).")
    write_markdown(out / "summary.md", f"""# Deployment check (the paper's real-world 2v2, in simulation)

{header}

Every policy was exported to ONNX (largest difference to the torch actor over 2000 rollout
observations per defender: {parity:.1e}) and played through ONNX Runtime, one session per
defender fed only its own observation. Mean over the episodes, then mean and spread
(population std) over the seeds. {yardstick}

The paper's real-world 2v2 result for EMFAC (Crazyflies, motion capture): success
{paper['success']} +- {paper['success_std']} %, collisions {paper['collision']} +-
{paper['collision_std']} %.

{markdown_table(table, cols, fmt="{:.2f}")}
The faults (GameConfig fields, docs/environment.md):

{fault_lines}

A lost defender caps the success rate at (n - 1) / n (a spent defender intercepts no second
attacker): 50 % at 2v2, 80 % at 5v5.

![deployment](deployment.png)
""" + missing_note(missing))


def _aggregate(rows, conds, scales, policies):
    table = []
    for pol, c, s in [(p, c, s) for p in policies for c in conds for s in scales]:
        rs = [r for r in rows if r["condition"] == c and r["scale"] == f"{s}v{s}"
              and r["policy"] == pol]
        if not rs:
            continue

        def ms(key, scale=1.0, rs=rs):
            v = [scale * r[key] for r in rs]
            return statistics.fmean(v), statistics.pstdev(v) if len(v) > 1 else 0.0

        succ, succ_sd = ms("success_rate", 100)
        coll, coll_sd = ms("collision_rate", 100)
        br, br_sd = ms("breaches")
        table.append({"policy": pol, "condition": c, "scale": f"{s}v{s}", "seeds": len(rs),
                      "success_%": succ, "success_std": succ_sd, "collision_%": coll,
                      "collision_std": coll_sd, "breaches": br, "breaches_std": br_sd})
    return table


def _plot(table, conds, scales, path, policies):
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.4), gridspec_kw={"width_ratios": [3, 2]})
    x = np.arange(len(conds))
    groups = [(p, s) for p in policies for s in scales]
    width = 0.8 / len(groups)
    colours = ["#1f77b4", "#aec7e8", "#7f7f7f", "#c7c7c7", "#2ca02c", "#98df8a"]
    for ax, key, label in ((axes[0], "success", "success rate (%)"),
                           (axes[1], "collision", "collision rate (%)")):
        for i, (pol, s) in enumerate(groups):
            rs = {r["condition"]: r for r in table
                  if r["scale"] == f"{s}v{s}" and r["policy"] == pol}
            mean = [rs[c][f"{key}_%"] if c in rs else np.nan for c in conds]
            sd = [rs[c][f"{key}_std"] if c in rs else np.nan for c in conds]
            how = "scripted" if pol == "rule_based" else "ONNX Runtime"
            ax.bar(x + (i - (len(groups) - 1) / 2) * width, mean, width, yerr=sd, capsize=2,
                   color=colours[i % len(colours)], label=f"{pol} {s}v{s} ({how})")
        paper = PAPER_REAL_WORLD[key]
        ax.axhline(paper, color="black", linestyle="--", linewidth=1,
                   label=f"paper, real-world 2v2 EMFAC: {paper} %")
        ax.set_xticks(x, conds, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(label)
    # room above the bars for the legends
    axes[0].set_ylim(0, 135)
    axes[0].set_yticks(range(0, 101, 20))
    axes[0].legend(fontsize=7, loc="upper center", ncol=3)
    top = max([r["collision_%"] + r["collision_std"] for r in table] + [PAPER_REAL_WORLD["collision"]])
    axes[1].set_ylim(0, 1.6 * top + 1e-6)
    axes[1].legend(fontsize=7, loc="upper center", ncol=2)
    axes[0].set_title("interceptions under each fault", fontsize=10)
    axes[1].set_title("defender collisions", fontsize=10)
    fig.tight_layout()
    save_png(fig, path)
