"""What the report's tables share: the scales and learners they list, the paper's ablation
figures, the store's rows grouped by ``(scale, algorithm, setting)`` and the formatting of
their cells (``emfac.experiments.store_report`` and ``emfac.experiments.claims``).

>>> _p_cell((0.89, (0.56, 1.0)))
'0.89 [0.56, 1.00]'
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np

from .learning import ABLATION_ALGOS, PAPER_ALGOS
from .report import markdown_table

SCALES = (5, 10, 20, 30, 50, 100)


# The learners of the paper's grid at 30 and 50 per side, and the command that trains it
SCALING_ALGOS = ("emfac", "emfac_wo_emf", "emfac_wo_att_s", "mtmfac", "itd3")
GRID_COMMAND = ("emfac experiment main_results budget=local 'scales=[{scale}]' "
                f"'algos=[{','.join(SCALING_ALGOS)}]' jobs=results/jobs")
GRID_SCALES, GRID_SEEDS = (30, 50), 3  # the paper's large scales, and the seeds it needs


def grid_runs(groups, scale: int) -> dict[str, int]:
    """The fresh runs at the defaults of each of ``SCALING_ALGOS`` at ``scale``."""
    return {a: len(groups.get((scale, a, "default"), [])) for a in SCALING_ALGOS}


def incomplete_grid_scales(groups) -> list[int]:
    """The ``GRID_SCALES`` where some learner of the grid has fewer than ``GRID_SEEDS`` runs."""
    return [s for s in GRID_SCALES if min(grid_runs(groups, s).values()) < GRID_SEEDS]


REFERENCES = ("planner", "planner_obs", "dagger")  # above the learners; rule_based below


LEARNERS = [a for a in PAPER_ALGOS if a != "rule_based"] + [
    a for a in ABLATION_ALGOS if a not in PAPER_ALGOS]


SCRIPTED = ("planner", "planner_obs", "rule_based")  # deterministic on the fixed games


# The paper's Table (ablation, 20 per side): success rate in percent, mean +- std
PAPER_ABLATION = {"emfac": (65.75, 6.73), "emfac_wo_att_a": (62.50, 9.90),
                  "emfac_wo_emf": (57.75, 12.30), "emfac_wo_att_s": (45.13, 4.68),
                  "emfac_wo_att_as": (42.88, 6.65), "mtmfac": (42.08, 8.42)}


ABLATION_NAMES = {"emfac": "EMFAC", "emfac_wo_att_a": "w/o Att-A", "emfac_wo_emf": "w/o EMF",
                  "emfac_wo_att_s": "w/o Att-S", "emfac_wo_att_as": "w/o Att-AS",
                  "mtmfac": "MTMFAC"}


# The orderings the paper's text draws from its ablation table
PAPER_ORDERINGS = (("emfac", "emfac_wo_att_a"), ("emfac", "emfac_wo_emf"),
                   ("emfac", "emfac_wo_att_s"), ("emfac", "emfac_wo_att_as"),
                   ("emfac_wo_att_a", "emfac_wo_att_s"), ("emfac_wo_att_s", "emfac_wo_att_as"),
                   ("emfac_wo_emf", "mtmfac"))


def _groups(rows, budget):
    out = defaultdict(list)
    for r in rows:
        if r["budget"] == budget and r["scale"] is not None:
            out[(r["scale"], r["algo"], r["setting"])].append(r)
    for rs in out.values():
        rs.sort(key=lambda r: r["seed"])
    return out


def _succ(rs):
    return [r["success_rate"] for r in rs]


def _mean_std(v) -> str:
    v = np.asarray(v, dtype=float)
    return f"{v.mean():.3f}" if len(v) == 1 else f"{v.mean():.3f} ± {v.std():.3f}"


def _iqm_cell(stats, name, v) -> str:
    point, ci = stats.iqm(name, v)
    return f"{point:.3f}" if ci is None else f"{point:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


# how a runs cell marks the runs whose code is not their recorded commit's
CODE_MARKS = {"dirty": "dirty", "unrecorded": "code unrecorded"}


def _runs(rs) -> str:
    """The number of runs, with how many were trained from a dirty tree or with their code
    version unrecorded (``3 (1 dirty)``)."""
    marks = [f"{sum(r['code'] == k for r in rs)} {shown}" for k, shown in CODE_MARKS.items()
             if any(r["code"] == k for r in rs)]
    return f"{len(rs)} ({', '.join(marks)})" if marks else str(len(rs))


def _p_cell(p) -> str:
    return "-" if p is None else f"{p[0]:.2f} [{p[1][0]:.2f}, {p[1][1]:.2f}]"


def _table(header, lines) -> str:
    """The rows (lists of cells, already formatted) under ``header``."""
    return markdown_table([dict(zip(header, line)) for line in lines], list(header))


def _order(algo: str) -> tuple:
    if algo in REFERENCES:
        return (0, REFERENCES.index(algo))
    if algo in LEARNERS:
        return (1, LEARNERS.index(algo))
    return (3, 0) if algo == "rule_based" else (2, algo)


def _label(algo: str) -> str:
    return {"planner": "planner (privileged)", "planner_obs": "planner_obs (observation, "
            "memory)", "dagger": "dagger (student of the planner)"}.get(algo, algo)


SWEEP_KEYS = ("algo.emfac.high_action_dim", "algo.emfac.attention_rate")


SWEEP_SCALE = 20  # the paper's sensitivity figure is at 20 per side


def _sweep_overrides(setting: str) -> dict | None:
    """``{key: value}`` of a setting that changes only EMFAC's high-level dimension and
    attention rate (``{}`` for ``default``); None for any other setting."""
    if setting == "default":
        return {}
    import yaml

    out = {}
    for part in setting.split("+"):
        key, eq, value = part.partition("=")
        if not eq or key not in SWEEP_KEYS:
            return None
        out[key] = yaml.safe_load(value)
    return out


def _sweep_point(setting: str, defaults: dict) -> tuple | None:
    """``(dim, k)`` of a sweep setting, the keys it leaves out at ``defaults``; None for any
    other setting."""
    changed = _sweep_overrides(setting)
    if changed is None:
        return None
    point = {**defaults, **changed}
    return tuple(float(point[k]) for k in SWEEP_KEYS)


def sweep_runs(groups, scale=SWEEP_SCALE) -> tuple[dict, tuple]:
    """``({(dim, k): EMFAC's runs there, by seed}, the recipe's own (dim, k))`` at ``scale``."""
    from .job_store import training_config

    base = training_config(f"emfac_{scale}v{scale}", ())
    defaults = {k: base[k] for k in SWEEP_KEYS}
    at = defaultdict(list)
    for (s, algo, setting), rs in groups.items():
        point = _sweep_point(setting, defaults) if (s, algo) == (scale, "emfac") else None
        if point is not None:
            at[point] += rs
    for rs in at.values():
        rs.sort(key=lambda r: r["seed"])
    return at, _sweep_point("default", defaults)
