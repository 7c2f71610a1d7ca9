"""The walk from the paper's settings to the defaults, from the job store: the ``walk`` block of
docs/learning.md and ``docs/figures/walk.png``, written by ``emfac experiment report``.

``emfac experiment walk`` trains the steps of ``emfac.recipes.paper_walk``: ``paper=true``,
then one group of the defaults' differences given back at a time (networks, target lag,
warm-up, noise, action repeat, turn rate, precision, the algorithm's own), ending at the
recipe as it is. A group that changes nothing at the scale (the precision up to 20 per side)
is the previous step's configuration, hence its job, and is listed once. Each step stands
against the step before it: which difference makes the paper's setting learn, and by how much.

>>> [name.split(" (")[0] for name, _ in walk_jobs("emfac", 5, [0], "local")]
['paper', 'networks', 'target_lag', 'warm_up', 'noise', 'action_repeat', 'turn_rate', 'algorithm']
"""
from __future__ import annotations

import itertools

import numpy as np

from .learning import BUDGETS, job
from .stats import verdict
from .store_tables import _iqm_cell, _mean_std, _p_cell, _runs, _succ, _table

WALK_ALGO, WALK_SCALE = "emfac", 5
WALK_SEEDS = (0, 1)


def walk_jobs(algo: str, scale: int, seeds, budget: str) -> list[tuple[str, list]]:
    """``[(step, [its job per seed])]``, a step whose configuration is the one before it
    left out; a step is named by the keys it gives the defaults' values back."""
    from emfac.recipes import paper_walk

    out, seen, before = [], set(), None
    for name, overrides in paper_walk(algo):
        jobs = [job(algo, scale, seed, budget, extra=overrides, tag=f"walk:{name}")
                for seed in seeds]
        keys = [o.split("=", 1)[0] for o in before or () if o not in overrides]
        before = overrides
        if jobs[0].key not in seen:
            seen.add(jobs[0].key)
            out.append((f"{name} ({', '.join(keys)})" if keys else name, jobs))
    return out


def _known_seeds(budget: str) -> range:
    """Every seed the budget's grids train, so a stored run of any of them is found."""
    return range(max(BUDGETS[budget]["sweep_seeds"] + BUDGETS[budget]["seeds"]) + 1)


def walk_keys(budget: str, algo: str = WALK_ALGO, scale: int = WALK_SCALE) -> set[str]:
    """The job keys of every step of the walk, for every seed the budget's grid knows."""
    seeds = _known_seeds(budget)
    return {j.key for _, jobs in walk_jobs(algo, scale, seeds, budget) for j in jobs}


def walk_steps(rows, budget, algo=WALK_ALGO, scale=WALK_SCALE) -> list[tuple[str, list]]:
    """``[(step, its stored rows by seed)]`` from the report's fresh ``rows``."""
    by_key = {r["key"]: r for r in rows if r["budget"] == budget}
    seeds = _known_seeds(budget)
    return [(name, [by_key[j.key] for j in jobs if j.key in by_key])
            for name, jobs in walk_jobs(algo, scale, seeds, budget)]


def walk_block(rows, stats, budget, algo=WALK_ALGO, scale=WALK_SCALE) -> str:
    """Each step of the walk with its success, collisions and P(> the step before)."""
    steps = walk_steps(rows, budget, algo, scale)
    lines, previous = [], None
    for k, (name, rs) in enumerate(steps):
        v = _succ(rs)
        p = (stats.improvement(f"{budget}/{scale}/{algo}/walk/{name}>before", v, _succ(previous))
             if previous else None)
        lines.append([str(k), "the paper's settings (`paper=true`)" if k == 0 else
                      f"+ the defaults' {name}", _runs(rs),
                      _iqm_cell(stats, f"{budget}/{scale}/{algo}/walk/{name}", v) if v
                      else "not trained", _mean_std(v) if v else "-",
                      f"{np.mean([r['collision_rate'] for r in rs]):.4f}" if rs else "-",
                      f"{np.mean(v) - np.mean(_succ(previous)):+.3f}" if v and previous else "-",
                      _p_cell(p), verdict(p)])
        previous = rs
    trained = [(name, rs) for name, rs in steps if rs]
    reading = ""
    if len(trained) >= 2:
        gains = [(name, np.mean(_succ(rs)) - np.mean(_succ(before)))
                 for (_, before), (name, rs) in itertools.pairwise(trained)]
        name, gain = max(gains, key=lambda g: g[1])
        reading = (f"\nThe largest step between trained steps: the defaults' {name}, "
                   f"{gain:+.3f} in mean success.\n")
    return _table([f"step ({algo}, {scale}v{scale})", "what it changes", "runs",
                   "success IQM [95% CI]", "success mean ± std", "collisions",
                   "Δ mean against the step before", "P(> the step before) [95% CI]",
                   "against it"], lines) + reading


def plot_walk(rows, stats, budget, path, algo=WALK_ALGO, scale=WALK_SCALE) -> None:
    """Success at each step of the walk: each seed, and the IQM with its interval."""
    from .report import pyplot, save_png

    steps = walk_steps(rows, budget, algo, scale)
    if not any(rs for _, rs in steps):
        return
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.4))
    for k, (name, rs) in enumerate(steps):
        v = _succ(rs)
        if not v:
            continue
        ax.scatter([k] * len(v), v, color="0.6", s=10)
        point, ci = stats.iqm(f"{budget}/{scale}/{algo}/walk/{name}", v)
        ax.errorbar([k], [point], yerr=None if ci is None else
                    [[point - ci[0]], [ci[1] - point]], color="C0", marker="o", capsize=3)
    ax.set_xticks(range(len(steps)), ["paper", *(n.split(" (")[0] for n, _ in steps[1:])],
                  rotation=30, fontsize=8)
    ax.set_ylabel("evaluation success")
    ax.set_title(f"{algo} {scale}v{scale}: from the paper's settings to the defaults")
    ax.set_ylim(0, 1)
    fig.tight_layout()
    save_png(fig, path)


__all__ = ["WALK_ALGO", "WALK_SCALE", "WALK_SEEDS", "plot_walk", "walk_block", "walk_jobs",
           "walk_keys"]
