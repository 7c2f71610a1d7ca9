"""Reading the job store for the report: which results are fresh, what setting each one is,
and the generated blocks of a Markdown file.

>>> block = "<!-- report:x -->\\nold\\n<!-- /report:x -->"
>>> fill_blocks("a\\n" + block + "\\nb\\n", {"x": "new\\n"})
'a\\n<!-- report:x -->\\nnew\\n<!-- /report:x -->\\nb\\n'
"""
from __future__ import annotations

import json
import re
from pathlib import Path

from .job_store import code_status, stored_difference, training_config
from .learning import BUDGETS, budget_overrides
from .levers import LENGTHS, LEVERS, length_frames
from .registry import ExperimentError

CONTROLS = ("missile_agile", "missile_sluggish", "acceleration", "velocity")
# settings named in the tables that are not levers
NAMED = {"memoryless": ("algo.planner_memory=false",)}


def fill_blocks(text: str, blocks: dict[str, str], prefix: str = "report",
                keep_others: bool = False) -> str:
    """``text`` with the body of every ``<prefix>:<name>`` block (the lines between
    ``<!-- <prefix>:<name> -->`` and ``<!-- /<prefix>:<name> -->``) replaced by
    ``blocks[name]``. A block not in ``blocks`` is an error (a misspelt name would silently
    stay old) unless ``keep_others``, where it stays as it is."""
    pattern = re.compile(rf"(<!-- {prefix}:(?P<name>[\w-]+) -->\n)(?P<body>.*?)"
                         rf"(<!-- /{prefix}:(?P=name) -->)", re.DOTALL)

    def body(m):
        name = m.group("name")
        if name not in blocks and keep_others:
            return m.group(0)
        if name not in blocks:
            raise ExperimentError(f"unknown {prefix} block {name!r}; known: {sorted(blocks)}")
        return m.group(1) + blocks[name] + m.group(4)

    return pattern.sub(body, text)


def read_store(store: Path) -> tuple[list[dict], list[str], list[str]]:
    """``(fresh results, stale keys with the differing keys, legacy keys)`` of a job store."""
    fresh, stale, legacy = [], [], []
    for path in sorted(Path(store).glob("*.json")):
        result = json.loads(path.read_text())
        have = result.get("config")
        if have is None:
            legacy.append(path.stem)
            continue
        want = training_config(result["recipe"], result.get("overrides") or ())
        diff = stored_difference(want, have)
        if diff:
            stale.append(f"{path.stem} ({', '.join(sorted(diff)[:4])})")
        else:
            fresh.append(result)
    return fresh, stale, legacy


def _split_recipe(recipe: str) -> tuple[str, int | None]:
    """``(algorithm, defenders per side)``; None for a recipe of another environment."""
    from emfac.recipes import SCALE_RE, split_name

    algo, scale = split_name(recipe)
    m = SCALE_RE.match(scale)
    return algo, int(m.group(1)) if m else None


def _budget(overrides: tuple[str, ...]) -> tuple[str | None, tuple[str, ...]]:
    """The budget whose overrides a job's start with, and the overrides after them."""
    for name in sorted(BUDGETS, key=lambda b: -len(BUDGETS[b]["overrides"])):
        head = budget_overrides(name)
        if overrides[:len(head)] == head:
            rest = overrides[len(head):]
            return name, tuple(o for o in rest if not o.startswith("seed="))
    return None, overrides


def _value(override: str):
    import yaml

    key, _, v = override.partition("=")
    return key, yaml.safe_load(v) if v else None


def setting_of(result: dict) -> tuple[str | None, str]:
    """``(budget, setting)`` of a stored result: ``default`` when its configuration is its
    recipe's at that budget, else the names of the override groups it adds (``LEVERS``,
    ``NAMED``, ``LENGTHS``), joined by ``+``, with any other override
    spelt out."""
    budget, extra = _budget(tuple(result.get("overrides") or ()))
    if budget is None:
        return None, " ".join(extra)
    base = training_config(result["recipe"], (*budget_overrides(budget),
                                              f"seed={result['seed']}"))
    if not stored_difference(base, result["config"]):
        return budget, "default"

    def changes(o: str) -> bool:  # what the default already is says nothing (turn rate)
        key, value = _value(o)
        return base.get(key, object()) != value

    extra = [o for o in extra if changes(o)]
    order = [*LEVERS, *NAMED, *LENGTHS]
    groups = {name: [o for o in group if changes(o)]
              for name, group in {**LEVERS, **NAMED}.items()}
    names = []
    # the largest group first; of equal groups the first listed (turn_rate_mask, spelt at
    # the turn-rate default, is mask_done)
    for name, group in sorted(groups.items(), key=lambda g: (-len(g[1]), order.index(g[0]))):
        if group and all(o in extra for o in group):
            names.append(name)
            extra = [o for o in extra if o not in group]
    lengths = {length_frames(name, budget): name for name in LENGTHS}  # frames -> lever
    for o in list(extra):
        key, v = _value(o)
        if key == "trainer.total_frames" and isinstance(v, int) and v in lengths:
            names.append(lengths[v])
            extra.remove(o)
    names.sort(key=lambda n: order.index(n) if n in order else len(order))
    return budget, "+".join([*names, *extra])


def rows_of(results: list[dict]) -> list[dict]:
    rows = []
    for r in results:
        algo, scale = _split_recipe(r["recipe"])
        budget, setting = setting_of(r)
        rows.append({"algo": algo, "scale": scale, "seed": r["seed"], "budget": budget,
                     "setting": setting, "key": r["key"], "code": code_status(r),
                     **{k: r.get(k) for k in ("success_rate", "collision_rate", "test_reward",
                                              "updates", "wall_time_s")},
                     **{c: r.get(f"success_{c}") for c in CONTROLS},
                     "_curve": r.get("curve") or []})
    return rows
