"""The learning experiments of Section V-B: curves, rates, sensitivity, ablation, run time.

They are grids of training jobs (algorithm x scale x seed x setting) over the recipes, with
their budgets below; results are the runs' own ``summary.json`` and ``metrics.csv``.
"""

from __future__ import annotations

import hashlib
from collections import defaultdict
from pathlib import Path

import numpy as np

from .job_store import Job, add_runs, config_difference, lookup, make_job
from .registry import ExperimentError, experiment
from .report import markdown_table, pyplot, save_png, write_csv, write_markdown
from .runner import run_jobs, stopped_at

# the paper's Section V-B algorithms, and EMFAC w/o EMF so that one grid holds every baseline
PAPER_ALGOS = ["rule_based", "iddpg", "itd3", "maddpg", "matd3", "haddpg", "hatd3", "mtmfac",
               "emfac_wo_emf", "emfac"]
ABLATION_ALGOS = ["emfac", "emfac_wo_att_s", "emfac_wo_att_a", "emfac_wo_att_as", "emfac_wo_emf",
                  "mtmfac"]

# What each budget trains: scales, seeds, frames per run, the overrides that make it fit, the
# scale of the ablation and sensitivity runs, and the sensitivity sweep (its seeds, dims, k).
_SMOKE = ["env.num_envs=2", "trainer.frames_per_batch=64", "trainer.init_random_frames=64",
          "trainer.learning_starts=64", "trainer.updates_per_batch=2", "trainer.batch_size=32",
          "eval.episodes=2", "eval.num_envs=2", "eval.every_frames=0",
          "checkpoint.every_frames=0", "logger.every_frames=64", "env.kwargs.max_steps=40"]
BUDGETS = {
    "smoke": {"scales": [2], "seeds": [0], "frames": 192, "overrides": _SMOKE, "big_scale": 3,
              "sweep_seeds": [0], "dims": [2, 4], "rates": [0.0, 0.3]},
    # the length the 5v5 curves need to flatten at the defaults (docs/learning.md): ~23 000
    # updates, 10-40 minutes of one core per run here, so the grid spans several sessions
    # (the job store resumes it)
    "local": {"scales": [5, 10], "seeds": [0, 1, 2], "frames": 393_216,
              "overrides": ["eval.every_frames=40960"], "big_scale": 10,
              "sweep_seeds": [0, 1], "dims": [2, 4, 8, 12], "rates": [0.0, 0.3, 0.6, 1.0]},
    "paper": {"scales": [10, 20, 30, 50], "seeds": [0, 1, 2, 3, 4], "frames": 1_000_000,
              "overrides": [], "big_scale": 20, "sweep_seeds": [0, 1, 2, 3, 4],
              "dims": [2, 4, 6, 8, 10, 12], "rates": [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]},
}


def available(algos):
    from emfac.recipes import algorithms

    have = set(algorithms())
    return [a for a in algos if a in have]


def budget_overrides(budget: str) -> tuple[str, ...]:
    """What every job of ``budget`` starts with: its overrides and its length."""
    b = BUDGETS[budget]
    return (*b["overrides"], f"trainer.total_frames={b['frames']}")


def job(algo, scale, seed, budget, extra=(), tag=None) -> Job:
    """The job of one grid point, keyed by its resolved configuration; its legacy key is the
    hash of the override spelling that results stored before configurations were recorded
    were kept under."""
    overrides = (*budget_overrides(budget), f"seed={seed}", *extra)
    digest = hashlib.sha1(" ".join(overrides).encode()).hexdigest()[:8]
    recipe = f"{algo}_{scale}v{scale}"
    return make_job(recipe, seed, overrides,
                    tags={"algo": algo, "scale": scale, "seed": seed, "setting": tag or ""},
                    legacy_key=f"{recipe}-s{seed}-{digest}")


def _run(cfg, jobs, out):
    """The jobs' results, trained where missing; with ``train=false`` the stored ones only,
    and the keys of the others (for the summary to list)."""
    if cfg.add_runs:
        try:
            added = add_runs(jobs, Path(cfg.jobs), list(cfg.add_runs))
        except ValueError as e:
            raise ExperimentError(str(e)) from None
        for key in added:
            print(f"added to {cfg.jobs}: {key}")
    results = run_jobs(jobs, Path(cfg.jobs), launcher=cfg.launcher, workers=cfg.workers,
                       train=cfg.train, legacy=bool(cfg.legacy),
                       # a smoke run is a test's, never a result the docs draw
                       allow_dirty=bool(cfg.allow_dirty) or cfg.budget == "smoke",
                       clean_only=bool(cfg.clean_only))
    have = {r["key"] for r in results}
    missing = []
    for j in jobs:
        if j.key not in have:
            status, _, reason = lookup(j, Path(cfg.jobs))
            if status == "missing" and (progress := stopped_at(j, Path(cfg.jobs))):
                status, reason = "unfinished", progress
            missing.append(f"{j.key} ({status}: {reason})" if reason else j.key)
    if not cfg.train:
        for m in missing:
            print(f"not trained yet: {m}")
    return results, missing


def _final_rows(results):
    keys = ("success_rate", "collision_rate", "test_reward", "wall_time_s", "frames")
    return [{**_labelled(r), **{k: r.get(k) for k in keys}} for r in results]


def _labelled(result) -> dict:
    """A result's tags, its setting marked ``(legacy)`` when it is a legacy result."""
    tags = dict(result["tags"])
    if result.get("legacy"):
        tags["setting"] = (tags.get("setting", "") + " (legacy)").strip()
    return tags


def _aggregate(rows, by=("algo", "scale", "setting"),
               metrics=("test_reward", "success_rate", "collision_rate", "wall_time_s")):
    groups = defaultdict(list)
    for r in rows:
        groups[tuple(r[k] for k in by)].append(r)
    out = []
    for key, rs in groups.items():
        row = dict(zip(by, key))
        row["seeds"] = len(rs)
        for m in metrics:
            v = np.array([r[m] for r in rs if r.get(m) is not None], dtype=float)
            row[f"{m}_mean"] = float(v.mean()) if v.size else float("nan")
            row[f"{m}_std"] = float(v.std()) if v.size else float("nan")
        out.append(row)
    return out


def _curve_rows(results):
    rows = []
    for r in results:
        for c in r["curve"]:
            if c.get("eval_test_reward") is not None:
                rows.append({**r["tags"], "frames": c["frames"],
                             "eval_test_reward": c["eval_test_reward"],
                             "eval_success_rate": c["eval_success_rate"],
                             "eval_collision_rate": c["eval_collision_rate"]})
    return rows


def _plot_curves(curves, scales, path, metric="eval_test_reward", ylabel="test reward",
                 references=()):
    """One thin line per seed (runs stopped by wall time end at different frames), the
    seed mean where the seeds share evaluation points; ``references`` (final rows of
    policies that do not learn, e.g. the rule-based one) are dashed horizontal lines."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(scales), figsize=(4.2 * len(scales), 3.3), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    every_algo = sorted({c["algo"] for c in curves})  # one colour per algorithm in all panels
    legend = {}
    for ax, scale in zip(axes[0], scales):
        runs = defaultdict(list)
        for c in curves:
            if c["scale"] == scale:
                runs[(c["algo"], c["seed"], c["setting"])].append((c["frames"], c[metric]))
        algos = sorted({k[0] for k in runs})
        for algo in algos:
            color = colors[every_algo.index(algo) % len(colors)]
            shared = defaultdict(list)
            for (a, _, _), pts in runs.items():
                if a != algo:
                    continue
                pts.sort()
                ax.plot(*zip(*pts), color=color, alpha=0.35, linewidth=0.8)
                for f, v in pts:
                    shared[f].append(v)
            n_seeds = max(len(v) for v in shared.values())
            xs = sorted(f for f, v in shared.items() if len(v) == n_seeds)
            (line,) = ax.plot(xs, [np.mean(shared[f]) for f in xs], color=color, marker="o",
                              markersize=3)
            legend.setdefault(f"{algo} ({n_seeds} seeds)", line)
        final_key = metric.removeprefix("eval_")
        for r in references:
            if r["scale"] == scale and r.get(final_key) is not None:
                ax.axhline(r[final_key], color="0.4", linestyle="--", linewidth=1)
                ax.annotate(r["algo"], (0.99, r[final_key]), ha="right", va="bottom",
                            xycoords=("axes fraction", "data"), fontsize=7, color="0.3")
        ax.set_title(f"{scale}v{scale}")
        ax.set_xlabel("frames")
        ax.set_ylabel(ylabel)
    fig.legend(list(legend.values()), list(legend), fontsize=7, loc="center left",
               bbox_to_anchor=(1.0, 0.5), frameon=False)
    fig.tight_layout()
    save_png(fig, path)


def missing_note(missing) -> str:
    """The summary's line naming the jobs a ``train=false`` report lacks ('' when none)."""
    if not missing:
        return ""
    runs = "1 run" if len(missing) == 1 else f"{len(missing)} runs"
    return (f"\n**Not trained yet ({runs}; `train=false` reports the store as it "
            "is):** " + ", ".join(f"`{k}`" for k in missing) + "\n")


def _summary(title, cfg, table_rows, columns, note="", missing=()):
    return (f"# {title}\n\nBudget `{cfg.budget}`; command: `emfac experiment` with "
            f"`budget={cfg.budget}`.\n\n{note}\n\n" + markdown_table(table_rows, columns)
            + missing_note(missing))


_COLS = ["algo", "scale", "seeds", "test_reward_mean", "test_reward_std", "success_rate_mean",
         "success_rate_std", "collision_rate_mean", "collision_rate_std"]


def _grid(cfg, out, algos):
    """The grid's jobs, run. ``scales`` and ``seeds`` (None: the budget's) pick a part of
    it: a part trains the same jobs as the whole grid, so a grid too big for one invocation is
    taken in parts through the job store."""
    b = BUDGETS[cfg.budget]
    b = {**b, "scales": list(cfg.scales or b["scales"]), "seeds": list(cfg.seeds or b["seeds"])}
    jobs = [job(a, s, seed, cfg.budget) for s in b["scales"] for a in available(algos)
            for seed in b["seeds"]]
    return (b, *_run(cfg, jobs, out))


@experiment("main_results", {"algos": PAPER_ALGOS, "scales": None, "seeds": None})
def main_results(cfg, out: Path) -> None:
    """Learning curves (evaluation test reward) of every algorithm at every scale."""
    b, results, missing = _grid(cfg, out, list(cfg.algos))
    curves = _curve_rows(results)
    write_csv(out / "curves.csv", curves)
    final = _aggregate(_final_rows(results))
    write_csv(out / "final.csv", final)
    learnt = {c["algo"] for c in curves}
    refs = [r for r in _final_rows(results) if r["algo"] not in learnt and r["seed"] == 0]
    _plot_curves(curves, b["scales"], out / "learning_curves.png", references=refs)
    _plot_curves(curves, b["scales"], out / "success_curves.png", metric="eval_success_rate",
                 ylabel="success rate", references=refs)
    write_markdown(out / "summary.md", _summary(
        "Learning curves", cfg, final, _COLS,
        "![curves](learning_curves.png)\n![success](success_curves.png)", missing))


@experiment("rates", {"algos": PAPER_ALGOS, "scales": None, "seeds": None})
def rates(cfg, out: Path) -> None:
    """Success and collision rates at the end of training, per algorithm and scale."""
    b, results, missing = _grid(cfg, out, list(cfg.algos))
    final = _aggregate(_final_rows(results))
    write_csv(out / "rates.csv", final)
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.3))
    algos = sorted({r["algo"] for r in final})
    width = 0.8 / max(1, len(algos))
    for k, (metric, ax) in enumerate(zip(("success_rate", "collision_rate"), axes)):
        for i, algo in enumerate(algos):
            rows = [r for r in final if r["algo"] == algo and r["scale"] in b["scales"]]
            x = np.array([b["scales"].index(r["scale"]) for r in rows]) + i * width
            ax.bar(x, [r[f"{metric}_mean"] for r in rows], width,
                   yerr=[r[f"{metric}_std"] for r in rows], label=algo)
        ax.set_xticks(np.arange(len(b["scales"])) + 0.4 - width / 2,
                      [f"{s}v{s}" for s in b["scales"]])
        ax.set_title(metric.replace("_", " "))
    axes[1].legend(fontsize=7)
    save_png(fig, out / "rates.png")
    write_markdown(out / "summary.md", _summary("Success and collision rates", cfg, final, _COLS,
                                                "![rates](rates.png)", missing))


@experiment("runtime", {"algos": PAPER_ALGOS, "scales": None, "seeds": None})
def runtime(cfg, out: Path) -> None:
    """Wall time per algorithm and scale (seconds per 1000 frames, training included)."""
    b, results, missing = _grid(cfg, out, list(cfg.algos))
    rows = [{**r["tags"], "wall_time_s": r["wall_time_s"], "frames": r["frames"],
             "s_per_kframe": 1000 * r["wall_time_s"] / r["frames"]}
            for r in results if r["frames"]]  # a scripted policy trains nothing
    write_csv(out / "runtime.csv", rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.3))
    for algo in sorted({r["algo"] for r in rows}):
        pts = defaultdict(list)
        for r in rows:
            if r["algo"] == algo:
                pts[r["scale"]].append(r["s_per_kframe"])
        xs = sorted(pts)
        ax.plot(xs, [np.mean(pts[x]) for x in xs], marker="o", label=algo)
    ax.set_xlabel("defenders per side")
    ax.set_ylabel("wall seconds per 1000 frames")
    ax.legend(fontsize=7)
    save_png(fig, out / "runtime.png")
    agg = _aggregate([{**r, "test_reward": None, "success_rate": None, "collision_rate": None}
                      for r in rows])
    write_markdown(out / "summary.md", _summary(
        "Run time", cfg, agg, ["algo", "scale", "seeds", "wall_time_s_mean", "wall_time_s_std"],
        f"Each run trains {b['frames']} frames. ![runtime](runtime.png)", missing))


def _big_scale(cfg) -> int:
    """The scale of the ablation and the sensitivity sweep: ``scale``, or the budget's."""
    return int(BUDGETS[cfg.budget]["big_scale"] if cfg.scale is None else cfg.scale)


def _settings_jobs(cfg, settings) -> list[Job]:
    """EMFAC's jobs of a sweep: ``settings`` is ``[(value, overrides), ...]``.

    A setting whose overrides leave the recipe as it is (dimension 4 at k 0.3 today) is
    main_results' EMFAC job, so the sweep reuses that run instead of training the same
    configuration again under a second key."""
    from omegaconf import OmegaConf

    from emfac.recipes import compose

    seeds = list(cfg.seeds or BUDGETS[cfg.budget]["sweep_seeds"])
    n = _big_scale(cfg)
    recipe = f"emfac_{n}v{n}"
    as_it_is = OmegaConf.to_container(compose(recipe), resolve=True)

    def extra(ov):
        # the store's own test of "the same configuration", as add_runs applies it
        return ov if config_difference(Job(key="", recipe=recipe, overrides=ov), as_it_is) else ()

    kept = [(x, extra(ov)) for x, ov in settings]  # one composition per setting, not per seed
    return [job("emfac", n, seed, cfg.budget, extra=ov, tag=str(x))
            for x, ov in kept for seed in seeds]


def _settings_summary(results, jobs, settings, xlabel, out, fname):
    """One sweep's table and figure from the results of all of the experiment's jobs."""
    tags = {j.key: j.tags for j in jobs}
    # a run shared by both sweeps (dim 4, k 0.3) takes each sweep's tag in its own copy
    mine = [{**r, "tags": tags[r["key"]]} for r in results if r["key"] in tags]
    final = _aggregate(_final_rows(mine))
    write_csv(out / f"{fname}.csv", final)
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.1))
    rows = {r["setting"]: r for r in final}
    xs = [str(x) for x, _ in settings if str(x) in rows]
    for ax, metric in zip(axes, ("test_reward", "success_rate", "collision_rate")):
        ax.errorbar(range(len(xs)), [rows[x][f"{metric}_mean"] for x in xs],
                    yerr=[rows[x][f"{metric}_std"] for x in xs], marker="o", capsize=3)
        ax.set_xticks(range(len(xs)), xs)
        ax.set_xlabel(xlabel)
        ax.set_title(metric.replace("_", " "))
    save_png(fig, out / f"{fname}.png")
    return final


# the paper's sensitivity sweep holds k at 0.3 while the dimension varies, and the dimension
# at 4 while k varies
SWEEP_RATE, SWEEP_DIM = 0.3, 4


@experiment("sensitivity", {"dims": None, "rates": None, "seeds": None, "scale": None})
def sensitivity(cfg, out: Path) -> None:
    """EMFAC's sensitivity to the high-level action dimension (k = 0.3) and to k (dim 4).

    ``dims``, ``rates``, ``seeds`` and ``scale`` default to the budget's sweep (``BUDGETS``);
    ``seeds`` trains or draws a part of it."""
    dims = list(cfg.dims or BUDGETS[cfg.budget]["dims"])
    ks = list(cfg.rates or BUDGETS[cfg.budget]["rates"])
    dim_sweep = [(d, (f"algo.emfac.high_action_dim={d}",
                      f"algo.emfac.attention_rate={SWEEP_RATE}")) for d in dims]
    k_sweep = [(k, (f"algo.emfac.high_action_dim={SWEEP_DIM}", f"algo.emfac.attention_rate={k}"))
               for k in ks]
    dim_jobs, k_jobs = _settings_jobs(cfg, dim_sweep), _settings_jobs(cfg, k_sweep)
    # one run of the whole sweep, so a run added by hand is matched against both halves
    results, missing = _run(cfg, list({j.key: j for j in dim_jobs + k_jobs}.values()), out)
    a = _settings_summary(results, dim_jobs, dim_sweep, "high-level action dimension", out,
                          "high_level_dim")
    b = _settings_summary(results, k_jobs, k_sweep, "attention rate k", out, "attention_rate")
    cols = ["setting", "seeds", "test_reward_mean", "test_reward_std", "success_rate_mean",
            "collision_rate_mean"]
    n = _big_scale(cfg)
    write_markdown(out / "summary.md",
                   _summary(f"Sensitivity at {n}v{n}: high-level dimension", cfg, a, cols,
                            "![dim](high_level_dim.png) ![k](attention_rate.png)",
                            missing)
                   + "\n## Attention rate k\n\n" + markdown_table(b, cols))


@experiment("ablation", {"algos": ABLATION_ALGOS, "seeds": None, "scale": None})
def ablation(cfg, out: Path) -> None:
    """EMFAC and its ablations (and MTMFAC) at the big scale: the paper's ablation table.

    ``seeds`` (default: the budget's) trains or draws a part; ``scale`` (default: the
    budget's big scale; the paper's is 20) picks another. The jobs are ``main_results``' at
    that scale, so a store holding those runs is reused.
    """
    b = BUDGETS[cfg.budget]
    scale = _big_scale(cfg)
    jobs = [job(a, scale, seed, cfg.budget) for a in available(list(cfg.algos))
            for seed in (cfg.seeds or b["seeds"])]
    results, missing = _run(cfg, jobs, out)
    final = _aggregate(_final_rows(results))
    write_csv(out / "ablation.csv", final)
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    names = [r["algo"] for r in final]
    for ax, metric in zip(axes, ("test_reward", "success_rate", "collision_rate")):
        ax.bar(names, [r[f"{metric}_mean"] for r in final],
               yerr=[r[f"{metric}_std"] for r in final], capsize=3)
        ax.set_title(f"{metric.replace('_', ' ')} at {scale}v{scale}")
        ax.tick_params(axis="x", rotation=35, labelsize=7)
    save_png(fig, out / "ablation.png")
    write_markdown(out / "summary.md", _summary(f"Ablation at {scale}v{scale}", cfg, final,
                                                _COLS, "![ablation](ablation.png)", missing))


def curves_from_run_dirs(run_dirs) -> tuple[list[dict], list[dict]]:
    """Evaluation curves and final summaries of finished ``runs/<recipe>/<id>/`` folders."""
    import csv
    import json

    curves, finals = [], []
    for d in map(Path, run_dirs):
        s = json.loads((d / "summary.json").read_text())
        algo, scale = s["recipe"].rsplit("_", 1)
        tags = {"algo": algo, "scale": int(scale.split("v")[0]), "seed": s["seed"], "setting": ""}
        with open(d / "metrics.csv", newline="") as f:
            for r in csv.DictReader(f):
                if r.get("eval_test_reward"):
                    curves.append({**tags, "frames": float(r["frames"]),
                                   **{k: float(r[k]) for k in ("eval_test_reward",
                                                               "eval_success_rate",
                                                               "eval_collision_rate")}})
        finals.append({**tags, **{k: s.get(k) for k in ("success_rate", "collision_rate",
                                                         "test_reward", "wall_time_s",
                                                         "frames")}})
    return curves, finals


def main(argv=None) -> None:
    """``python -m emfac.experiments.learning RUN_DIR... --out PNG``: curves of finished runs."""
    import argparse

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    curves, finals = curves_from_run_dirs([d for d in a.run_dirs
                                           if (Path(d) / "summary.json").exists()])
    scales = sorted({c["scale"] for c in curves})
    out = Path(a.out)
    _plot_curves(curves, scales, out)
    _plot_curves(curves, scales, out.with_name(out.stem + "_success.png"),
                 metric="eval_success_rate", ylabel="success rate")
    print(markdown_table(_aggregate(finals), _COLS))


if __name__ == "__main__":
    main()
