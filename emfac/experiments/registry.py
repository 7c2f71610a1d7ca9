"""The experiments' registry: what an experiment module imports to register itself.

It imports no experiment module, so ``emfac.experiments`` can import the experiment modules
(which register themselves here) without their importing it back.
"""
from __future__ import annotations

from collections.abc import Callable

from emfac.registry import Registry

EXPERIMENTS = Registry("experiment")
BUDGETS = ("smoke", "local", "paper")
COMMON = {"budget": "local", "launcher": "local", "workers": None, "out": None, "jobs": None,
          "seed": 0, "train": True, "add_runs": None, "legacy": False,
          "allow_dirty": False, "clean_only": False}


class ExperimentError(ValueError):
    pass


def experiment(name: str, defaults: dict | None = None) -> Callable:
    """Register ``fn(cfg, out: Path) -> None`` under ``name`` with its config ``defaults``."""

    def deco(fn):
        fn.defaults = {**COMMON, **(defaults or {})}
        EXPERIMENTS.register(name)(fn)
        return fn

    return deco
