"""The learning levers (one change from a recipe at a time, at an equal budget of updates) and
what the observation hides (the reference planners on each observation): ``emfac experiment
levers`` and ``emfac experiment observation_split`` (docs/learning.md, "Levers")."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from .learning import (
    BUDGETS,
    _aggregate,
    _curve_rows,
    _run,
    _summary,
    available,
    job,
)
from .registry import ExperimentError, experiment
from .report import pyplot, save_png, write_csv, write_markdown

# The learning levers, each one change from the recipe as it is (``base``), measured at an
# equal budget of updates (docs/learning.md, "Levers"). A lever is data: its overrides.
LEVERS = {
    "base": (),
    "paper_obs": ("env.kwargs.obs_turn_rate=false",),  # the paper's observation
    "turn_rate": ("env.kwargs.obs_turn_rate=true",),   # the default: base, spelt out
    "target_features": ("env.kwargs.obs_extra_target_features=true",),
    "turn_rate_target": ("env.kwargs.obs_turn_rate=true",
                         "env.kwargs.obs_extra_target_features=true"),
    "mask_done": ("algo.mask_done_agents=true",),
    "turn_rate_mask": ("env.kwargs.obs_turn_rate=true", "algo.mask_done_agents=true"),
    "batch_512": ("trainer.batch_size=512",),
    "updates_x2": ("trainer.updates_per_batch=128",),
    # 3-step returns (the window stops at each defender's own done): the capture bonus reaches
    # the critic's target three decisions sooner
    "nstep_3": ("trainer.n_step=3",),
    # the paper's exploration (0.1) for the missiles, which integrate the turn command; the
    # rotorcraft keep the default's 0.05 (0.1 is 18 degrees of a velocity type's heading)
    "explore_missile_0.1": (
        "algo.exploration_noise_by_control={missile_agile: 0.1, missile_sluggish: 0.1}",),
    # HER's action_l2 (the centralised critics' default, 0.1): keeps a deterministic actor off
    # tanh's saturation, where the critic's gradient no longer reaches it
    "action_penalty": ("algo.action_penalty=0.1",),
    # a tenth of it, for the centralised critics with reward_x0.1: the penalty against a critic
    # a tenth as large at the weight it had against the paper's reward
    "action_penalty_0.01": ("algo.action_penalty=0.01",),
    # the reward's collision term ten times the paper's alpha_4 (-0.03 per neighbour closer
    # than d_safe per step): the success and collision rates stay the measures
    "collision_x10": ("env.kwargs.reward_collision=-0.3",),
    # a penalty that ramps up inside twice d_safe (as the planner's avoidance zone), so the
    # pairs that fly side by side for several decisions are pushed apart before they collide
    "proximity": ("env.kwargs.reward_proximity=-0.3",),
    # the capture bonus against the approach term (alpha_2 three times the paper's), and the
    # whole reward's scale (every alpha a tenth: the critic's targets a tenth as large)
    "capture_x3": ("env.kwargs.reward_capture=30.0",),
    "reward_x0.1": ("env.kwargs.reward_step=-0.001", "env.kwargs.reward_capture=1.0",
                    "env.kwargs.reward_approach=1.0", "env.kwargs.reward_collision=-0.003"),
    # an asymmetric critic: the own observation and action and the simulator's state (the
    # attackers' velocities among it); the actor reads what it read
    "asymmetric_critic": ("algo.critic_input=local_state",),
    # the update's matmuls in bfloat16 (emfac/precision.py; weights, optimiser state, targets
    # and losses stay float32): whether it learns as well as float32 does
    "bfloat16": ("trainer.precision=bfloat16",),
    # a quarter of a 20v20 minibatch's (frame, agent) rows through the critic heads
    # (docs/trainer.md, "Agent rows"): whether fewer rows learn as every row does
    "agent_rows_1280": ("trainer.agent_rows=1280",),
}
# the budget's frames times this; length_x0.5 with updates_x2 gives twice the updates per
# frame at the default's number of updates
LENGTHS = {"length_x0.5": 0.5, "length_x2": 2, "length_x4": 4}
_CONTROL_COLS = [f"success_{c}_mean" for c in
                 ("missile_agile", "missile_sluggish", "acceleration", "velocity")]


def length_frames(name: str, budget: str) -> int:
    """The total frames of the length lever ``name`` (a ``LENGTHS`` key) at ``budget``."""
    return int(LENGTHS[name] * BUDGETS[budget]["frames"])


def _lever_overrides(name: str, budget: str) -> tuple[str, ...]:
    """The overrides of a lever, or of levers joined by ``+`` (``turn_rate+length_x4``)."""
    if "+" in name:
        return tuple(o for part in name.split("+") for o in _lever_overrides(part, budget))
    if name in LENGTHS:
        return (f"trainer.total_frames={length_frames(name, budget)}",)
    if name not in LEVERS:
        raise ExperimentError(f"unknown lever {name!r}; known: {sorted([*LEVERS, *LENGTHS])}")
    return LEVERS[name]


@experiment("levers", {"algos": ["itd3"], "levers": ["base", "turn_rate"], "seeds": None,
                       "scale": 5})
def levers(cfg, out: Path) -> None:
    """One learning lever at a time (``LEVERS``) against the recipe as it is, at an equal
    budget of updates: success, collisions and success per control variant.

    ``algos``, ``levers``, ``seeds`` (default: the budget's) and ``scale`` pick the grid; the
    ``base`` lever is main_results' job, so its stored runs are reused.
    """
    seeds = list(cfg.seeds or BUDGETS[cfg.budget]["seeds"])
    scale = int(cfg.scale)
    jobs = {}
    for a in available(list(cfg.algos)):
        for lv in cfg.levers:
            for seed in seeds:
                j = job(a, scale, seed, cfg.budget, extra=_lever_overrides(lv, cfg.budget),
                        tag=lv)
                jobs.setdefault(j.key, j)  # a lever that spells out the recipe is its base
    # the top line and the paper's baseline on the same games (scripted: seconds)
    for ref in available(["planner", "rule_based"]):
        j = job(ref, scale, 0, cfg.budget, tag="reference")
        jobs.setdefault(j.key, j)
    jobs = list(jobs.values())
    results, missing = _run(cfg, jobs, out)
    tags = {j.key: j.tags for j in jobs}  # a stored base job carries main_results' tags
    results = [{**r, "tags": tags[r["key"]]} for r in results]
    rows = [{**r["tags"], **{k: r.get(k) for k in ("success_rate", "collision_rate",
                                                   "test_reward", "wall_time_s", "frames",
                                                   "updates")},
             **{c[:-5]: r.get(c[:-5]) for c in _CONTROL_COLS}} for r in results]
    final = _aggregate(rows, metrics=("test_reward", "success_rate", "collision_rate",
                                      "wall_time_s", *(c[:-5] for c in _CONTROL_COLS)))
    write_csv(out / "levers.csv", final)
    curves = _curve_rows(results)
    write_csv(out / "curves.csv", curves)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for (algo, lever) in sorted({(c["algo"], c["setting"]) for c in curves}):
        pts = defaultdict(list)
        for c in curves:
            if (c["algo"], c["setting"]) == (algo, lever):
                pts[c["frames"]].append(c["eval_success_rate"])
        xs = sorted(pts)
        ax.plot(xs, [np.mean(pts[x]) for x in xs], marker=".", label=f"{algo} {lever}")
    ax.set_xlabel("frames")
    ax.set_ylabel("evaluation success (mean over seeds)")
    ax.legend(fontsize=7)
    save_png(fig, out / "levers.png")
    cols = ["algo", "setting", "seeds", "success_rate_mean", "success_rate_std",
            "collision_rate_mean", *_CONTROL_COLS]
    write_markdown(out / "summary.md", _summary(f"Levers at {scale}v{scale}", cfg, final, cols,
                                                "![levers](levers.png)", missing))


@experiment("walk", {"algo": "emfac", "scale": 5, "seeds": [0, 1]})
def walk(cfg, out: Path) -> None:
    """From ``paper=true`` to the recipe's defaults, one group of differences at a time
    (``emfac.recipes.paper_walk``): success and collisions per step.

    ``algo``, ``scale`` and ``seeds`` pick the walk; its last step is the recipe as it is,
    main_results' job, so the stored default runs are reused.
    """
    from .walk import walk_jobs

    steps = walk_jobs(str(cfg.algo), int(cfg.scale), list(cfg.seeds), cfg.budget)
    jobs = [j for _, js in steps for j in js]
    results, missing = _run(cfg, jobs, out)
    have = {r["key"]: r for r in results}
    rows = [{"step": k, "what": name, "seed": j.tags["seed"],
             **{m: have[j.key].get(m) for m in ("success_rate", "collision_rate")}}
            for k, (name, js) in enumerate(steps) for j in js if j.key in have]
    write_csv(out / "walk.csv", rows or [{"step": ""}])
    lines = "\n".join(f"- {k} {name}: " + (", ".join(
        f"{have[j.key]['success_rate']:.3f}" for j in js if j.key in have) or "not trained")
        for k, (name, js) in enumerate(steps))
    write_markdown(out / "summary.md", f"# The walk from the paper to the defaults "
                   f"({cfg.algo}, {cfg.scale}v{cfg.scale})\n\nSuccess per seed:\n\n{lines}\n"
                   + ("\nMissing: " + ", ".join(missing) + "\n" if missing else ""))


# What the observation hides: the reference planners on what each observation carries
OBSERVATIONS = {
    "paper": ("env.kwargs.obs_turn_rate=false",),
    "turn_rate": ("env.kwargs.obs_turn_rate=true",),
    "turn_rate_target": ("env.kwargs.obs_turn_rate=true",
                         "env.kwargs.obs_extra_target_features=true"),
}
PLANNERS = {  # name: (recipe algorithm, overrides, the observations it is played on)
    "planner (privileged)": ("planner", (), ["paper"]),
    "planner_obs (memory)": ("planner_obs", (), list(OBSERVATIONS)),
    "planner_obs (memoryless)": ("planner_obs", ("algo.planner_memory=false",),
                                 list(OBSERVATIONS)),
    "rule_based": ("rule_based", (), ["paper"]),
}


@experiment("observation_split", {"scales": [5, 10, 20]})
def observation_split(cfg, out: Path) -> None:
    """The reference planners (``perimeter_defense.planner``) on the fixed evaluation games:
    privileged, on the observation with a memory, and memoryless on the paper's observation
    and with the own turn rate and the target features added. Success per control variant
    shows which types each observation loses. Scripted: seconds per job."""
    jobs = []
    for scale in cfg.scales:
        for name, (algo, ov, observations) in PLANNERS.items():
            for o in observations:
                jobs.append(job(algo, scale, 0, cfg.budget, extra=(*ov, *OBSERVATIONS[o]),
                                tag=f"{name}|{o}"))
    results, missing = _run(cfg, jobs, out)
    tags = {j.key: j.tags for j in jobs}  # a stored rule_based job carries main_results' tags
    rows = []
    for r in results:
        name, o = tags[r["key"]]["setting"].split("|")
        rows.append({"scale": tags[r["key"]]["scale"], "policy": name, "observation": o,
                     **{k: r.get(k) for k in ("success_rate", "collision_rate")},
                     **{c[:-5]: r.get(c[:-5]) for c in _CONTROL_COLS}})
    order = {j.tags["setting"]: i for i, j in enumerate(jobs)}
    rows.sort(key=lambda r: (r["scale"], order[f"{r['policy']}|{r['observation']}"]))
    write_csv(out / "observation_split.csv", rows)
    cols = ["scale", "policy", "observation", "success_rate", "collision_rate",
            *[c[:-5] for c in _CONTROL_COLS]]
    write_markdown(out / "summary.md", _summary(
        "What the observation hides: the reference planners", cfg, rows, cols, "", missing))
