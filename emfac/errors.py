"""The project's error classes, in a module that imports nothing of the project.

Any module may raise them without importing the module that defines the concept (the
environments table, the recipe loader, the extras), so no import runs in a circle.
``emfac.recipes.RecipeError``, ``emfac.trainer.CheckpointError`` and
``emfac.extras.MissingExtra`` stay importable from where they were.
"""
from __future__ import annotations


class RecipeError(ValueError):
    """Bad recipe name, key or value; the CLI turns it into exit code 2."""


class CheckpointError(RecipeError):
    """No usable checkpoint is left (missing, truncated or garbage files); exit code 2."""


class CheckpointMismatch(CheckpointError, RuntimeError):
    """A checkpoint saved by another recipe or version: its tensors do not fit."""


class MissingExtra(RecipeError):
    """An optional dependency is not installed (the CLI prints the one line, exit code 2)."""
