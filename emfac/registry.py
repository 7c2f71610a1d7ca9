"""Name -> factory registries: the extension points a recipe chooses from by name.

A recipe names its parts (``algo.actor``, ``algo.critic_input``, ``algo.loss``,
``algo.actor_update``, ``algo.aux_losses``); the trainer looks them up here and has no
``if algo == ...`` branch. Later algorithms register new entries (mean-field or attention
critic inputs, sequential actor updates, representation losses) without touching the trainer.
"""
from __future__ import annotations

from collections.abc import Callable


class Registry(dict):
    def __init__(self, kind: str):
        super().__init__()
        self.kind = kind

    def register(self, name: str) -> Callable:
        def deco(fn):
            if name in self:
                raise KeyError(f"{self.kind} {name!r} registered twice")
            self[name] = fn
            return fn

        return deco

    def get_or_raise(self, name: str):
        if name not in self:
            raise KeyError(
                f"unknown {self.kind} {name!r}; known: {', '.join(sorted(self))}"
            )
        return self[name]


ACTORS = Registry("actor")
CRITIC_INPUTS = Registry("critic input builder")
LOSSES = Registry("loss")
ACTOR_UPDATES = Registry("actor update rule")
AUX_LOSSES = Registry("auxiliary loss")
