"""EMFAC and its off-policy baselines on TorchRL: modules, losses, trainer, recipes, CLI.

Entry points: ``emfac.recipes.compose``, ``emfac.trainer.start_run`` / ``resume_run``,
``emfac.evaluate.evaluate``, the registries of ``emfac.registry``, and the ``emfac`` console
script (``emfac.cli:main``). See docs/trainer.md.
"""

__version__ = "0.1.0"
