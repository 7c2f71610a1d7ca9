"""The results tables and figures of ``docs/``, generated from the job store.

``emfac experiment report jobs=results/jobs`` reads every stored result, keeps the *fresh* ones
(whose recorded configuration is what their recipe and overrides resolve to now; stale and
legacy results are listed, never drawn), names each result's setting from its overrides
(``default`` when its configuration is the recipe's own at its budget, else the lever of
``LEVERS`` it is, or its overrides), and writes:

- ``<out>/summary.md`` with every table, ``<out>/results.csv`` with one row per result;
- the generated blocks of the Markdown files under ``docs`` and of the README beside it: the
  lines between
  ``<!-- report:<block> -->`` and ``<!-- /report:<block> -->`` (the rest of a file is prose
  and stays as it is);
- the figures under ``figures``.

Statistics over seeds are rliable's (Agarwal et al., 2021): the interquartile mean (IQM) with
a stratified-bootstrap 95% interval, and the probability of improvement P(X > Y) with its
interval. A row says "ahead" or "behind" only where that interval excludes 0.5. The mean and
the population standard deviation (numpy's ``std``, ``ddof=0``) stand beside them. With three
seeds the IQM equals the mean (a quarter of three runs trims none) and the bootstrap draws
from ten distinct resamples: the intervals are wide, and they say so. Each group's bootstrap
draws from its own seeded generator (a hash of its name), so the tables are the same on every
machine and a new result changes only the rows it belongs to (``stats.py``).
"""

from __future__ import annotations

from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from .claims import claims_block
from .job_store import code_status
from .learning import ABLATION_ALGOS, BUDGETS, PAPER_ALGOS, SWEEP_DIM, SWEEP_RATE
from .levers import LEVERS, OBSERVATIONS
from .registry import ExperimentError, experiment
from .report import pyplot, save_png, write_csv, write_markdown
from .scaling import plot_scaling, scaling_block
from .stats import MIN_RUNS, Stats, verdict
from .store_reading import CONTROLS, fill_blocks, read_store, rows_of
from .store_tables import (
    ABLATION_NAMES,
    PAPER_ABLATION,
    PAPER_ORDERINGS,
    REFERENCES,
    SCALES,
    SCRIPTED,
    SWEEP_SCALE,
    _groups,
    _iqm_cell,
    _label,
    _mean_std,
    _order,
    _p_cell,
    _runs,
    _succ,
    _sweep_overrides,
    _table,
    sweep_runs,
)
from .walk import plot_walk, walk_block, walk_keys

# --- the blocks -------------------------------------------------------------------------------

def defaults_block(groups, stats, budget) -> str:
    """Per scale: every algorithm at its recipe's defaults."""
    parts = []
    for scale in SCALES:
        at = {a: rs for (s, a, st), rs in groups.items() if s == scale and st == "default"}
        if not at:
            continue
        itd3 = _succ(at.get("itd3", []))
        lines = []
        for algo in sorted(at, key=_order):
            rs, v = at[algo], _succ(at[algo])
            learner = algo not in (*REFERENCES, *SCRIPTED)
            p = (stats.improvement(f"{budget}/{scale}/{algo}>itd3", v, itd3)
                 if learner and algo != "itd3" else None)
            updates = np.mean([r["updates"] or 0 for r in rs])
            lines.append([_label(algo), _runs(rs), _iqm_cell(stats, f"{budget}/{scale}/{algo}", v),
                          _mean_std(v), f"{np.mean([r['collision_rate'] for r in rs]):.4f}",
                          _p_cell(p), verdict(p),
                          f"{int(updates):,}".replace(",", " ") if updates else "-",
                          f"{np.mean([r['wall_time_s'] or 0 for r in rs]) / 60:.0f}"
                          if updates else "-"])
        missing = [a for a in sorted({*PAPER_ALGOS, *ABLATION_ALGOS}, key=_order) if a not in at]
        parts.append(
            f"**{scale}v{scale}**\n\n" + _table(
                ["algorithm", "runs", "success IQM [95% CI]", "success mean ± std",
                 "collisions", "P(> ITD3) [95% CI]", "against ITD3", "updates",
                 "minutes per run"], lines)
            + (f"\nNot trained at the defaults at {scale}v{scale}: "
               + ", ".join(missing) + ".\n" if missing else ""))
    return "\n".join(parts) if parts else "(no stored results at the defaults)\n"


def by_type_block(groups) -> str:
    """Success per control variant of the dynamics types, at the defaults."""
    lines = []
    for (scale, algo, setting), rs in sorted(groups.items(),
                                              key=lambda g: (g[0][0], _order(g[0][1]))):
        if setting != "default":
            continue
        cells = [f"{np.mean([r[c] for r in rs]):.3f}" if all(r[c] is not None for r in rs)
                 else "-" for c in CONTROLS]
        lines.append([f"{scale}v{scale}", _label(algo), _runs(rs), *cells])
    return _table(["scale", "algorithm", "runs", *CONTROLS], lines) if lines else "(none)\n"


def levers_block(groups, stats, budget) -> str:
    """Every setting other than the default, against the same algorithm's default."""
    lines = []
    walk = walk_keys(budget)
    for (scale, algo, setting), rs in sorted(
            groups.items(), key=lambda g: (g[0][0], _order(g[0][1]), g[0][2])):
        if setting == "default" or algo in SCRIPTED or (  # the sweep has its own block
                (scale, algo) == (SWEEP_SCALE, "emfac") and _sweep_overrides(setting)):
            continue
        if all(r["key"] in walk for r in rs) and setting not in LEVERS:  # the walk's own
            continue
        base = groups.get((scale, algo, "default"), [])
        v, b = _succ(rs), _succ(base)
        p = stats.improvement(f"{budget}/{scale}/{algo}/{setting}>default", v, b)
        delta = f"{np.mean(v) - np.mean(b):+.3f}" if b else "-"
        lines.append([f"{scale}v{scale}", algo, setting, _runs(rs),
                      _iqm_cell(stats, f"{budget}/{scale}/{algo}/{setting}", v), _mean_std(v),
                      f"{np.mean([r['collision_rate'] for r in rs]):.4f}", delta, _p_cell(p),
                      verdict(p)])
    return _table(["scale", "algorithm", "setting", "runs", "success IQM [95% CI]",
                   "success mean ± std", "collisions", "Δ mean against default",
                   "P(> default) [95% CI]", "against default"], lines) if lines else "(none)\n"


def observation_block(groups) -> str:
    """The scripted policies on what each observation carries: success, collisions and
    success per control variant, per scale."""
    policies = [("planner (privileged)", "planner", "", ["paper"]),
                ("planner_obs (memory)", "planner_obs", "", list(OBSERVATIONS)),
                ("planner_obs (memoryless)", "planner_obs", "memoryless", list(OBSERVATIONS)),
                ("rule_based", "rule_based", "", ["paper"])]
    lever = {"paper": "paper_obs", "turn_rate": "", "turn_rate_target": "target_features"}
    shown = {"paper": "paper", "turn_rate": "+ turn rate",
             "turn_rate_target": "+ turn rate + target features"}
    lines = []
    for scale in SCALES:
        for name, algo, variant, observations in policies:
            for o in observations:
                setting = "+".join(s for s in (lever[o], variant) if s) or "default"
                rs = groups.get((scale, algo, setting))
                if rs:
                    r = rs[0]
                    lines.append([scale, name, shown[o], f"{r['success_rate']:.3f}",
                                  f"{r['collision_rate']:.4f}",
                                  *(f"{r[c]:.3f}" for c in CONTROLS)])
    return _table(["scale", "policy", "observation", "success", "collisions", *CONTROLS],
                  lines) if lines else "(none)\n"


def ablation_block(groups, stats, budget, scale=20) -> str:
    """The paper's ablation table beside the stored runs at the same scale, and each of the
    paper's orderings with the probability that it holds."""
    runs = {a: groups.get((scale, a, "default"), []) for a in PAPER_ABLATION}
    at = {a: _succ(rs) for a, rs in runs.items()}
    lines = []
    for a, (mean, std) in PAPER_ABLATION.items():
        v = at[a]
        lines.append([ABLATION_NAMES[a], f"{mean / 100:.4f} ± {std / 100:.4f}", _runs(runs[a]),
                      _iqm_cell(stats, f"{budget}/{scale}/{a}", v) if v else "not trained",
                      _mean_std(v) if v else "-"])
    for ref in ("itd3", "rule_based", "planner"):
        rs = groups.get((scale, ref, "default"), [])
        v = _succ(rs)
        if v:
            lines.append([_label(ref), "-", _runs(rs), _iqm_cell(stats, f"{budget}/{scale}/{ref}", v),
                          _mean_std(v)])
    orders = []
    for x, y in PAPER_ORDERINGS:
        p = stats.improvement(f"{budget}/{scale}/{x}>{y}", at[x], at[y])
        holds = {"ahead": "holds", "behind": "reversed", "not separated": "not separated",
                 "-": f"too few runs ({len(at[x])} and {len(at[y])}; {MIN_RUNS} each needed)"}[verdict(p)]
        orders.append([f"{ABLATION_NAMES[x]} > {ABLATION_NAMES[y]}", _p_cell(p), holds])
    return (_table(["variant", "paper (mean ± std over its seeds)", "runs",
                    "success IQM [95% CI]", "success mean ± std"], lines)
            + "\n" + _table(["the paper's ordering", "P(holds) [95% CI]", "here"], orders))










def sensitivity_block(groups, stats, budget, scale=SWEEP_SCALE) -> str:
    """The paper's sensitivity sweep at ``scale``: the high-level dimension at k =
    ``SWEEP_RATE`` and the attention rate k at dimension ``SWEEP_DIM`` (``BUDGETS[budget]``'s
    dims and rates), each point against the recipe's own setting."""
    at, own = sweep_runs(groups, scale)
    ref = _succ(at[own])
    b = BUDGETS[budget]
    parts = []
    for title, points in (
            (f"high-level dimension (k = {SWEEP_RATE:g})",
             [(float(d), float(SWEEP_RATE)) for d in b["dims"]]),
            (f"attention rate k (dimension {SWEEP_DIM})",
             [(float(SWEEP_DIM), float(k)) for k in b["rates"]])):
        lines = []
        for point in points:
            rs = at.get(point, [])
            v = _succ(rs)
            shown = f"{point[0]:g}" if title.startswith("high") else f"{point[1]:g}"
            # the recipe's own point is the defaults table's row: the same bootstrap
            name = f"{budget}/{scale}/emfac" + ("" if point == own
                                                 else f"/sweep/{point[0]:g}/{point[1]:g}")
            p = None if point == own else stats.improvement(f"{name}>own", v, ref)
            lines.append([shown + (" (the recipe's)" if point == own else ""), _runs(rs),
                          _iqm_cell(stats, name, v) if v else "not trained",
                          _mean_std(v) if v else "-",
                          f"{np.mean([r['collision_rate'] for r in rs]):.4f}" if rs else "-",
                          _p_cell(p), verdict(p)])
        parts.append(_table([title, "runs", "success IQM [95% CI]", "success mean ± std",
                             "collisions", "P(> the recipe's) [95% CI]", "against it"], lines))
    return "\n".join(parts)


def headline_block(groups, stats, budget, scale=5) -> str:
    """One line per algorithm at 5v5: the README's summary."""
    lines = []
    for algo in ("planner", "emfac", "itd3", "rule_based"):
        rs = groups.get((scale, algo, "default"))
        if rs:
            what = ("3 seeds" if len(rs) == 3 else f"{len(rs)} runs") if algo not in SCRIPTED \
                else "scripted"
            if (runs := _runs(rs)) != str(len(rs)):  # the runs not from their commit's code
                what += f"; {runs.split('(', 1)[1][:-1]}"
            lines.append(f"- {_label(algo)}: success {_mean_std(_succ(rs))} ({what}), "
                         f"collisions {np.mean([r['collision_rate'] for r in rs]):.4f}")
    b = BUDGETS[budget]
    frames = f"{b['frames']:,}".replace(",", " ")
    return (f"At {scale}v{scale}, the `{budget}` budget ({frames} frames per run):\n\n"
            + "\n".join(lines) + "\n")


def store_block(fresh, stale, legacy) -> str:
    code = Counter(code_status(r) for r in fresh)
    return (f"The store holds {len(fresh)} fresh results, {len(stale)} stale and "
            f"{len(legacy)} legacy (neither is drawn). Of the fresh, {code['clean']} were "
            f"trained from their recorded commit, {code['dirty']} from a tree whose code "
            f"differed from it (marked *dirty* in the runs cells) and {code['unrecorded']} "
            f"have no recorded code version (adopted legacy results, marked *code "
            f"unrecorded*).\n"
            + (("\nStale (the keys that differ from what the job resolves to): "
                + "; ".join(stale) + ".\n") if stale else ""))


# --- figures ----------------------------------------------------------------------------------

def plot_curves(groups, path: Path) -> None:
    """Evaluation success against updates at the defaults, one panel per scale: the mean
    over seeds (thin: each seed), the scripted policies as dashed lines."""
    scales = [s for s in SCALES if any(k[0] == s and k[2] == "default" for k in groups)]
    if not scales:
        return
    plt = pyplot()
    fig, axes = plt.subplots(1, len(scales), figsize=(4.4 * len(scales), 3.4), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    algos = sorted({k[1] for k in groups if k[2] == "default" and k[1] not in SCRIPTED},
                   key=_order)
    for ax, scale in zip(axes[0], scales):
        for algo in sorted({k[1] for k in groups if k[0] == scale and k[2] == "default"},
                           key=_order):
            rs = groups[(scale, algo, "default")]
            if algo in SCRIPTED:
                y = np.mean(_succ(rs))
                ax.axhline(y, color="0.4", linestyle="--", linewidth=1)
                ax.annotate(algo, (0.99, y), ha="right", va="bottom", fontsize=7, color="0.3",
                            xycoords=("axes fraction", "data"))
                continue
            color = colors[algos.index(algo) % len(colors)]
            pts = defaultdict(list)
            for r in rs:
                c = [(p["updates"], p["eval_success_rate"]) for p in r["_curve"]
                     if p.get("eval_success_rate") is not None]
                if c:
                    ax.plot(*zip(*c), color=color, alpha=0.3, linewidth=0.8)
                for u, s in c:
                    pts[u].append(s)
            xs = [u for u in sorted(pts) if len(pts[u]) == len(rs)]
            ax.plot(xs, [np.mean(pts[u]) for u in xs], color=color, marker="o", markersize=3,
                    label=f"{algo} ({len(rs)})")
        ax.set_title(f"{scale}v{scale}")
        ax.set_xlabel("updates")
        ax.set_ylabel("evaluation success")
        ax.set_ylim(0, 1)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    save_png(fig, path)


# --- the command ------------------------------------------------------------------------------

def make_report(store: Path, budget: str = "local", reps: int = 1000):
    """``(blocks, rows, groups)``: every generated block's Markdown, one row per fresh
    result, and the rows of the budget grouped by ``(scale, algorithm, setting)``."""
    if not Path(store).is_dir():
        raise ExperimentError(f"no job store at {store}")
    fresh, stale, legacy = read_store(Path(store))
    rows = rows_of(fresh)
    groups = _groups(rows, budget)
    stats = Stats(reps)
    blocks = {
        "store": store_block(fresh, stale, legacy),
        "headline": headline_block(groups, stats, budget),
        "defaults": defaults_block(groups, stats, budget),
        "by_type": by_type_block(groups),
        "levers": levers_block(groups, stats, budget),
        "observation": observation_block(groups),
        "ablation": ablation_block(groups, stats, budget),
        "sensitivity": sensitivity_block(groups, stats, budget),
        "scaling": scaling_block(groups, stats, budget),
        "walk": walk_block(rows, stats, budget),
    }
    blocks["claims"] = claims_block(groups, stats, budget)
    return blocks, rows, groups


def doc_files(docs: Path) -> list[Path]:
    """The Markdown files whose blocks the report fills: ``docs/*.md`` and the README beside
    the docs folder."""
    readme = docs.resolve().parent / "README.md"
    return sorted(docs.glob("*.md")) + ([readme] if readme.exists() else [])


@experiment("report", {"docs": "docs", "figures": "docs/figures", "reps": 1000})
def report(cfg, out: Path) -> None:
    """Every results table and figure of the docs, from the job store (``jobs``): fresh
    results only, rliable's statistics over seeds; fills the ``report:`` blocks of
    ``docs/*.md`` (``docs=null``: only ``<out>``)."""
    if cfg.train is not True or cfg.add_runs or cfg.legacy:
        raise ExperimentError("report trains nothing and draws fresh results only: "
                              "train, add_runs and legacy do not apply")
    blocks, rows, groups = make_report(Path(cfg.jobs), cfg.budget, int(cfg.reps))
    write_csv(out / "results.csv", [{k: v for k, v in r.items() if k != "_curve"}
                                    for r in rows] or [{"key": ""}])
    text = f"# Results from `{cfg.jobs}` (budget `{cfg.budget}`)\n\n" + "\n".join(
        f"## {name}\n\n{body}" for name, body in blocks.items())
    write_markdown(out / "summary.md", text)
    if cfg.figures:
        Path(cfg.figures).mkdir(parents=True, exist_ok=True)
        plot_curves(groups, Path(cfg.figures) / "results_curves.png")
        plot_scaling(groups, Stats(int(cfg.reps)), cfg.budget, Path(cfg.figures) / "scaling.png")
        plot_walk(rows, Stats(int(cfg.reps)), cfg.budget, Path(cfg.figures) / "walk.png")
    if cfg.docs:
        from emfac.run_files import atomic_write

        for md in doc_files(Path(cfg.docs)):
            old = md.read_text()
            new = fill_blocks(old, blocks)
            if new != old:
                atomic_write(md, new)
                print(f"updated {md}")
