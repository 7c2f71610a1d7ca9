"""The paper's Section V claim by claim, from the job store: the ``claims`` block of
docs/claims.md, written by ``emfac experiment report``.

Each claim is a row: the paper's figure, the project's (IQM [95% CI] over its runs), the
probability of improvement where two learners are compared, and a verdict by the rule of
every table: *holds* where each interval the claim needs excludes 0.5 the paper's way,
*fails* where one excludes it the other way, *not separated* otherwise. A row that is not
separated says how many seeds per arm a separation would take at the spread observed
(:func:`seeds_to_separate`). A claim the store cannot hold (a computation, not a training
run) names the command that measures it.

>>> seeds_to_separate([0.90, 0.91, 0.92], [0.89, 0.90, 0.93])
128
>>> seeds_to_separate([0.9, 0.9], [0.9, 0.9]) is None
True
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from .learning import PAPER_ALGOS
from .stats import verdict
from .store_tables import (
    ABLATION_NAMES,
    GRID_COMMAND,
    GRID_SEEDS,
    PAPER_ABLATION,
    PAPER_ORDERINGS,
    SCALES,
    SCRIPTED,
    SWEEP_SCALE,
    _iqm_cell,
    _p_cell,
    _runs,
    _table,
    grid_runs,
    incomplete_grid_scales,
    sweep_runs,
)

# the learners EMFAC is compared with in the paper's main results
BASELINES = [a for a in PAPER_ALGOS if a not in ("emfac", *SCRIPTED)]
Z95 = 1.959964


def seeds_to_separate(xs, ys, most: int = 10_000) -> int | None:
    """The seeds per arm at which P(X > Y)'s 95 % interval would exclude 0.5, were each arm
    normal with its observed mean and the two arms' pooled spread: the smallest n with
    ``|A - 0.5| > 1.96 SE(A)``, A = Phi(d / sqrt 2) the probability of improvement at the
    standardised difference d, and SE the Hanley-McNeil (1982) standard error of A with n
    runs per arm. None when the means are equal (no count separates them); ``most + 1`` when
    more than ``most`` would be needed. It is asked of runs that did not separate, so the
    answer is at least one more than the smaller arm holds.
    """
    x, y = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    diff = float(x.mean() - y.mean())
    if diff == 0.0:
        return None
    spread = math.sqrt((x.var() * len(x) + y.var() * len(y)) / (len(x) + len(y)))
    # the runs held did not separate (the caller asks for those only), so at least one more
    floor = min(len(x), len(y)) + 1
    if spread == 0.0:
        return floor
    a = 0.5 * (1.0 + math.erf(abs(diff) / spread / 2.0))  # Phi(d / sqrt 2), d = |diff| / s
    q1, q2 = a / (2.0 - a), 2.0 * a * a / (1.0 + a)
    for n in range(floor, most + 1):
        se = math.sqrt(a * (1 - a) + (n - 1) * (q1 - a * a) + (n - 1) * (q2 - a * a)) / n
        if a - 0.5 > Z95 * se:
            return n
    return most + 1


def _seeds_cell(xs, ys) -> str:
    n = seeds_to_separate(xs, ys) if len(xs) and len(ys) else None
    if n is None:
        return "none separates equal means" if len(xs) and len(ys) else "-"
    return f"more than {n - 1:,}".replace(",", " ") if n > 10_000 else str(n)


def _one_way(p, want: str = "ahead") -> str:
    """The verdict of one comparison whose claim says X is ``want`` of Y."""
    v = verdict(p)
    other = "behind" if want == "ahead" else "ahead"
    return {want: "holds", other: "fails", "not separated": "not separated",
            "-": "too few runs"}[v]


def _metric(rs, key):
    return [r[key] for r in rs]


def _emfac_and_baselines(groups):
    """``(scale, EMFAC's runs, {baseline: its runs})`` at each scale that has both, at the
    defaults."""
    for scale in SCALES:
        em = groups.get((scale, "emfac", "default"), [])
        others = {a: groups[(scale, a, "default")] for a in BASELINES
                  if (scale, a, "default") in groups}
        if em and others:
            yield scale, em, others


def _best_rows(groups, stats, budget, key: str, shown: str) -> list[list]:
    """EMFAC against every baseline at each scale, on ``key`` (higher is better)."""
    lines = []
    for scale, em, others in _emfac_and_baselines(groups):
        ps = {a: stats.improvement(f"{budget}/{scale}/emfac>{a}/{key}", _metric(em, key),
                                   _metric(rs, key)) for a, rs in others.items()}
        verdicts = {a: _one_way(p) for a, p in ps.items()}
        worst = min(ps, key=lambda a: ps[a][0] if ps[a] else 1.0)
        open_ = [a for a, v in verdicts.items() if v != "holds"]
        verdict_ = ("fails" if "fails" in verdicts.values()
                    else "holds" if not open_ else "not separated")
        named = ", ".join(f"{a} {verdicts[a]}" for a in open_) or "ahead of every other"
        seeds = max((seeds_to_separate(_metric(em, key), _metric(others[a], key)) or 0
                     for a in open_ if verdicts[a] == "not separated"), default=0)
        lines.append([f"EMFAC best at {scale}v{scale} on {shown}", "figure (highest curve)",
                      (f"{_iqm_cell(stats, f'{budget}/{scale}/emfac/{key}', _metric(em, key))} "
                       f"({_runs(em)} runs; {len(others)} other learners)"),
                      f"{_p_cell(ps[worst])} (the lowest: against {worst})",
                      f"{verdict_} ({named})", str(seeds) if seeds else "-"])
    return lines


def _trend_rows(groups, stats, budget) -> list[list]:
    """EMFAC's success falling and its collisions rising from each scale to the next."""
    lines = []
    present = [s for s in SCALES if groups.get((s, "emfac", "default"))]
    for a, b in itertools.pairwise(present):
        ra, rb = (groups[(s, "emfac", "default")] for s in (a, b))
        for key, what, xs, ys in (
                ("success_rate", f"success falls from {a}v{a} to {b}v{b}", ra, rb),
                ("collision_rate", f"collisions rise from {a}v{a} to {b}v{b}", rb, ra)):
            x, y = _metric(xs, key), _metric(ys, key)
            p = stats.improvement(f"{budget}/trend/{a}>{b}/{key}", x, y)
            lines.append([f"EMFAC's {what}", "figure (every learner)",
                          (f"{np.mean(_metric(ra, key)):.4f} -> "
                           f"{np.mean(_metric(rb, key)):.4f} ({_runs(ra)} and {_runs(rb)} runs)"),
                          _p_cell(p), _one_way(p),
                          _seeds_cell(x, y) if _one_way(p) == "not separated" else "-"])
    return lines


def _collision_rows(groups, stats, budget) -> list[list]:
    """EMFAC colliding least of the learners at each scale."""
    lines = []
    for scale, em, others in _emfac_and_baselines(groups):
        neg = [-c for c in _metric(em, "collision_rate")]
        ps = {a: stats.improvement(f"{budget}/{scale}/emfac<{a}/collisions", neg,
                                   [-c for c in _metric(rs, "collision_rate")])
              for a, rs in others.items()}
        verdicts = {a: _one_way(p) for a, p in ps.items()}
        lowest = min(others, key=lambda a: np.mean(_metric(others[a], "collision_rate")))
        verdict_ = ("fails" if "fails" in verdicts.values()
                    else "holds" if all(v == "holds" for v in verdicts.values())
                    else "not separated")
        below = [a for a, v in verdicts.items() if v == "fails"]
        lines.append([f"EMFAC collides least at {scale}v{scale}", "figure (lowest curve)",
                      (f"{np.mean(_metric(em, 'collision_rate')):.4f} against {lowest}'s "
                       f"{np.mean(_metric(others[lowest], 'collision_rate')):.4f}, the "
                       f"others' lowest"), _p_cell(ps[lowest]) + f" (P(fewer than {lowest}))",
                      verdict_ + (f" ({', '.join(below)} collide less)" if below else ""),
                      _seeds_cell(neg, [-c for c in _metric(others[lowest], "collision_rate")])
                      if verdicts[lowest] == "not separated" else "-"])
    return lines


def _ablation_rows(groups, stats, budget, scale=20) -> list[list]:
    lines = []
    for x, y in PAPER_ORDERINGS:
        rx, ry = (groups.get((scale, a, "default"), []) for a in (x, y))
        px, py = PAPER_ABLATION[x][0] / 100, PAPER_ABLATION[y][0] / 100
        if not rx or not ry:
            lines.append([f"{ABLATION_NAMES[x]} > {ABLATION_NAMES[y]} at {scale}v{scale}",
                          f"{px:.3f} > {py:.3f}", "not trained", "-", "-", "-"])
            continue
        vx, vy = _metric(rx, "success_rate"), _metric(ry, "success_rate")
        p = stats.improvement(f"{budget}/{scale}/{x}>{y}", vx, vy)
        v = _one_way(p)
        lines.append([f"{ABLATION_NAMES[x]} > {ABLATION_NAMES[y]} at {scale}v{scale}",
                      f"{px:.3f} > {py:.3f}",
                      (f"{np.mean(vx):.3f} against {np.mean(vy):.3f} ({_runs(rx)} and "
                       f"{_runs(ry)} runs)"), _p_cell(p), v,
                      _seeds_cell(vx, vy) if v == "not separated" else "-"])
    return lines


def _sensitivity_rows(groups, stats, budget, scale=SWEEP_SCALE) -> list[list]:
    at, own = sweep_runs(groups, scale)
    ref = _metric(at.get(own, []), "success_rate")
    if not ref:
        return [["the sensitivity sweep", "figure", "not trained", "-", "-", "-"]]
    lines = []
    dims = sorted(p for p in at if p[1] == own[1] and p != own)
    name = f"{budget}/{scale}/emfac"
    ps = {p: stats.improvement(f"{name}/sweep/{p[0]:g}/{p[1]:g}>own",
                               _metric(at[p], "success_rate"), ref) for p in dims}
    moved = [f"{p[0]:g}" for p in dims if verdict(ps[p]) in ("ahead", "behind")]
    lines.append([f"success flat in the high-level dimension (k = {own[1]:g}, {scale}v{scale})",
                  "figure (flat from 2 to 12)",
                  ", ".join(f"{p[0]:g}: {np.mean(_metric(at[p], 'success_rate')):.3f}"
                            for p in sorted([*dims, own])),
                  "; ".join(f"{p[0]:g}: {_p_cell(ps[p])}" for p in dims) or "-",
                  ("fails (separated at " + ", ".join(moved) + ")") if moved else
                  "not trained" if not dims else
                  "too few runs" if any(ps[p] is None for p in dims) else
                  "holds (no dimension separated from the recipe's)",
                  "-"])
    for k, claim, want in ((0.0, "k = 0 poor", "behind"),
                           (1.0, "a very high k slightly worse", "behind")):
        point = (own[0], k)
        if point == own or point not in at:
            lines.append([f"{claim} ({scale}v{scale})", "figure", "not trained", "-", "-", "-"])
            continue
        v = _metric(at[point], "success_rate")
        p = stats.improvement(f"{name}/sweep/{point[0]:g}/{point[1]:g}>own", v, ref)
        lines.append([f"{claim} ({scale}v{scale}, dimension {own[0]:g})", "figure",
                      (f"{np.mean(v):.3f} against the recipe's k = {own[1]:g}: "
                       f"{np.mean(ref):.3f}"), _p_cell(p) + " (P(> the recipe's))",
                      _one_way(p, want), _seeds_cell(v, ref) if verdict(p) == "not separated"
                      else "-"])
    return lines


def _overhead_rows(groups) -> list[list]:
    lines = []
    for scale in SCALES:
        em, it = (groups.get((scale, a, "default"), []) for a in ("emfac", "itd3"))
        if em and it:
            te, ti = (np.mean([r["wall_time_s"] or 0 for r in rs]) / 60 for rs in (em, it))
            lines.append([f"EMFAC's training overhead at {scale}v{scale}",
                          "figure (modest increase)",
                          f"{te:.0f} against ITD3's {ti:.0f} minutes a run ({te / ti:.1f}x)",
                          "-", ("measured (runs that shared the cores; docs/performance.md "
                                "has the cost per update)"), "-"])
    return lines


ELSEWHERE = [
    ("the Nash strategies verified (both on Nash, each side deviating)", "figure",
     "`emfac experiment nash_verification budget=local` (docs/results.md)"),
    (("the high-level actions' variance: raw 0.46 and 3.59, embedded 0.11 and 0.07 (5v5, "
      "two types, dimension 2)"), "0.46, 3.59 -> 0.11, 0.07",
     "`emfac experiment high_level_actions budget=local` (docs/results.md)"),
    ("attention directed to close agents and similar bearings (5v5, k = 0.6)", "figure",
     "`emfac experiment attention budget=local` (docs/results.md)"),
    ("the real-world 2v2: EMFAC 98.78 % success", "98.78 ± 2.90 %",
     "`emfac experiment deployment` (docs/deployment.md), the deployment check under faults"),
]


def claims_block(groups, stats, budget) -> str:
    """Every claim of the paper's Section V that the store can check, with its verdict; the
    others name the command that measures them."""
    header = ["claim", "paper", "here", "P(X > Y) [95% CI]", "verdict",
              "seeds per arm to separate"]
    lines = [*_best_rows(groups, stats, budget, "success_rate", "success"),
             *_best_rows(groups, stats, budget, "test_reward", "test reward"),
             *_trend_rows(groups, stats, budget), *_collision_rows(groups, stats, budget),
             *_ablation_rows(groups, stats, budget), *_sensitivity_rows(groups, stats, budget),
             *_overhead_rows(groups)]
    for scale in incomplete_grid_scales(groups):
        have = ", ".join(f"{a} {k}" for a, k in grid_runs(groups, scale).items() if k)
        lines.append([f"the main results and the ablation at {scale}v{scale}", "figure",
                      (f"{'partly run (runs: ' + have + ')' if have else 'not run'}: "
                       f"`{GRID_COMMAND.format(scale=scale)}` ({GRID_SEEDS} seeds each)"),
                      "-", "partly run" if have else "not run", "-"])
    rest = [[claim, paper, f"not a training run: {command}", "-", "-", "-"]
            for claim, paper, command in ELSEWHERE]
    return _table(header, [*lines, *rest])


__all__ = ["BASELINES", "claims_block", "seeds_to_separate"]
