"""Success, collisions and the ablated parts' effect against the number of agents per side,
from the job store: the ``scaling`` block of docs/results.md and ``docs/figures/scaling.png``,
written by ``emfac experiment report``.

Every cell draws the defaults' runs at each scale of ``SCALES`` (5 to 100 per side), with the
statistics of every other table: an IQM with its 95% interval, and for an effect, the
difference of the means with P(EMFAC > the variant) and the seeds per arm a separation would
take at the spread observed. The reading under the tables is written from the same numbers,
so it says no more than they do.

>>> effect_trend([(5, 0.03, "ahead"), (20, 0.0, "not separated")])
'smaller at 20v20 than at 5v5, separated at 5v5 only'
>>> effect_trend([(50, 0.01, "-")])
'measured at 50v50 only, too few runs for an interval'
"""
from __future__ import annotations

import numpy as np

from .claims import _seeds_cell
from .stats import verdict
from .store_tables import (
    ABLATION_NAMES,
    GRID_COMMAND,
    GRID_SEEDS,
    SCALES,
    SCALING_ALGOS,
    _iqm_cell,
    _label,
    _p_cell,
    _runs,
    _succ,
    _table,
    incomplete_grid_scales,
)

# The scripted lines drawn beside the learners of the large-scale grid
SCALING_REFERENCES = ("planner", "rule_based")
# The parts whose effect is EMFAC minus EMFAC without them: the mean field, the attention
# over the state
EFFECTS = ("emfac_wo_emf", "emfac_wo_att_s")


def _at(groups, algo):
    """``{scale: runs}`` of ``algo`` at the defaults."""
    return {s: groups[(s, algo, "default")] for s in SCALES if (s, algo, "default") in groups}


def _collisions(rs) -> str:
    return f"{np.mean([r['collision_rate'] for r in rs]):.4f}"


def effect_rows(groups, stats, budget, variant: str) -> list[tuple]:
    """``(scale, EMFAC's runs, the variant's runs, Δ mean, P, verdict)`` at each scale that
    has both at the defaults."""
    em, other = _at(groups, "emfac"), _at(groups, variant)
    rows = []
    for s in SCALES:
        if s in em and s in other:
            x, y = _succ(em[s]), _succ(other[s])
            p = stats.improvement(f"{budget}/{s}/emfac>{variant}", x, y)
            rows.append((s, em[s], other[s], float(np.mean(x) - np.mean(y)), p, verdict(p)))
    return rows


def effect_trend(points) -> str:
    """How an effect moves with n, from ``[(scale, Δ mean, verdict)]``: where the largest
    scale's difference stands against the smallest's, and where it is separated."""
    if len(points) < 2:
        (s, _, v), = points
        return f"measured at {s}v{s} only, " + {
            "ahead": "separated there", "behind": "behind there",
            "not separated": "not separated there", "-": "too few runs for an interval"}[v]
    (s0, d0, _), (s1, d1, _) = points[0], points[-1]
    move = ("larger" if d1 > d0 else "smaller" if d1 < d0 else "the same")
    ahead = [f"{s}v{s}" for s, _, v in points if v == "ahead"]
    behind = [f"{s}v{s}" for s, _, v in points if v == "behind"]
    where = ("separated at every scale" if len(ahead) == len(points)
             else f"separated at {', '.join(ahead)} only" if ahead and not behind
             else f"ahead at {', '.join(ahead)} and behind at {', '.join(behind)}"
             if ahead else f"behind at {', '.join(behind)}" if behind
             else "separated at no scale")
    return f"{move} at {s1}v{s1} than at {s0}v{s0}, {where}"


def scaling_block(groups, stats, budget) -> str:
    """Success and collisions per learner against n; each ablated part's effect against n;
    a reading drawn from both."""
    lines = []
    for algo in (*SCALING_REFERENCES[:1], *SCALING_ALGOS, *SCALING_REFERENCES[1:]):
        at = _at(groups, algo)
        for s, rs in at.items():
            lines.append([_label(algo), f"{s}v{s}", _runs(rs),
                          _iqm_cell(stats, f"{budget}/{s}/{algo}", _succ(rs)), _collisions(rs)])
    if not lines:
        return "(no stored results at the defaults)\n"
    parts = [_table(["algorithm", "scale", "runs", "success IQM [95% CI]", "collisions"], lines)]
    reading = []
    for variant in EFFECTS:
        rows = effect_rows(groups, stats, budget, variant)
        name = f"EMFAC − {ABLATION_NAMES[variant]}"
        parts.append(_table(
            ["scale", "runs (EMFAC, " + ABLATION_NAMES[variant] + ")", f"{name} (mean)",
             f"P(EMFAC > {ABLATION_NAMES[variant]}) [95% CI]", "verdict",
             "seeds per arm to separate"],
            [[f"{s}v{s}", f"{_runs(x)}, {_runs(y)}", f"{d:+.3f}", _p_cell(p), v,
              _seeds_cell(_succ(x), _succ(y)) if v == "not separated" else "-"]
             for s, x, y, d, p, v in rows]) if rows else f"({name}: no scale has both)\n")
        if rows:
            reading.append(
                f"- {name}: " + ", ".join(f"{d:+.3f} at {s}v{s}" for s, _x, _y, d, _p, _v in rows)
                + f"; {effect_trend([(s, d, v) for s, _x, _y, d, _p, v in rows])}.")
    missing = incomplete_grid_scales(groups)
    if missing:
        reading.append(
            f"- The paper's grid ({GRID_SEEDS} seeds of each of {', '.join(SCALING_ALGOS)}) is "
            f"not complete at {', '.join(f'{s}v{s}' for s in missing)}: " + "; ".join(
                f"`{GRID_COMMAND.format(scale=s)}`" for s in missing) + ".")
    return "\n".join(parts) + "\n" + "\n".join(reading) + "\n"


def plot_scaling(groups, stats, budget, path) -> None:
    """Success and collisions against n per learner (IQM and its interval; the planner and
    the rule-based defence dashed), and P(EMFAC > each variant) against n."""
    from .report import pyplot, save_png

    if not any(_at(groups, a) for a in SCALING_ALGOS):
        return
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for algo in (*SCALING_ALGOS, *SCALING_REFERENCES):
        at = _at(groups, algo)
        if not at:
            continue
        xs = list(at)
        style = {"linestyle": "--", "color": "0.4" if algo == "planner" else "0.65"} \
            if algo in SCALING_REFERENCES else {}
        for ax, key in zip(axes[:2], ("success_rate", "collision_rate")):
            cells = [stats.iqm(f"{budget}/{s}/{algo}" + ("" if key == "success_rate"
                                                         else "/collisions"),
                               [r[key] for r in at[s]]) for s in xs]
            mid = [c[0] for c in cells]
            err = np.array([[c[0] - c[1][0], c[1][1] - c[0]] if c[1] else [0.0, 0.0]
                            for c in cells]).T
            ax.errorbar(xs, mid, yerr=err, marker="o", markersize=3, capsize=2, label=algo,
                        **style)
    for variant in EFFECTS:
        rows = [r for r in effect_rows(groups, stats, budget, variant) if r[4] is not None]
        if rows:
            ps = np.array([[r[4][0], r[4][0] - r[4][1][0], r[4][1][1] - r[4][0]] for r in rows])
            axes[2].errorbar([r[0] for r in rows], ps[:, 0], yerr=ps[:, 1:].T, marker="o",
                             capsize=2, label=f"P(EMFAC > {ABLATION_NAMES[variant]})")
    axes[2].axhline(0.5, color="0.5", linewidth=0.8)
    for ax, title in zip(axes, ("evaluation success", "collision rate",
                                "probability of improvement")):
        ax.set_xscale("log")
        ax.set_xticks(list(SCALES), [str(s) for s in SCALES])
        ax.set_xlabel("defenders per side")
        ax.set_title(title)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    axes[2].set_ylim(0, 1)
    fig.tight_layout()
    save_png(fig, path)


__all__ = ["EFFECTS", "SCALING_ALGOS", "effect_rows", "effect_trend", "plot_scaling",
           "scaling_block"]
