"""Section V of the paper as commands: ``emfac experiment <name> [key=value ...]``.

Every experiment writes into ``reports/<name>/`` a PNG (or several), the raw numbers as CSV and
a Markdown summary. Its config is data (an OmegaConf struct: a misspelt key is an error):

- ``budget``: ``smoke`` (seconds, used by the tests), ``local`` (fits a 2-core machine, about
  an hour at most), ``paper`` (the paper's scales and seeds, for a bigger machine);
- ``launcher``: ``local`` (a process pool sized to the machine) or ``ray``; ``workers``;
- ``train``: ``false`` trains nothing and reports the runs the job store holds, with the
  missing ones listed in the summary (a grid trained in parts, looked at midway);
- ``out``: the output folder (default ``reports/<name>``);
- ``jobs``: the job store (default ``reports/jobs``, shared by every experiment, so ``rates``
  and ``runtime`` reuse ``main_results``' runs and ``ablation`` its EMFAC and MTMFAC runs;
  ``<out>/jobs`` when ``out`` is given);
- ``add_runs``: folders of finished ``emfac train`` runs to store as the results of the jobs
  whose configuration they have (one torch thread, the same keys on everything trained), so
  a run trained by hand is not trained again (``emfac.experiments.job_store.add_runs``);
- ``legacy``: ``true`` draws the store's legacy results (stored before results recorded their
  configuration), labelled ``(legacy)``, instead of training their jobs again;
- ``allow_dirty``: ``true`` trains from a tree whose code (``emfac/``, ``envs/``,
  ``recipes/``, ``pyproject.toml``) differs from its commit; without it such a tree trains
  nothing (the ``smoke`` budget's throwaway runs aside). Each result records the commit and
  the diff's hash and files, and every table of the report marks the runs trained so;
- ``clean_only``: ``true`` trains again every result of the experiment that was not trained
  from its recorded commit's code (dirty, or adopted with no code version), replacing it;
- the experiment's own keys (see each experiment's ``DEFAULTS``).

Training runs are jobs cached in the job store by their resolved configuration (two spellings
of one configuration are one job): an interrupted experiment resumes, and a run two
experiments need is trained once. The store keeps one small ``<key>.json`` per finished run
(its summary, metrics rows, resolved configuration, code version, library versions and
machine) and the run folders under ``runs/``; ``emfac clean`` removes the run folders. A
stored result whose configuration is not what its job resolves to now (a default changed, or
the file was edited) is *stale*: never drawn, listed by ``train=false`` with the keys that
differ, trained again.
"""

from __future__ import annotations

import ast
from collections.abc import Sequence
from pathlib import Path

import yaml
from omegaconf import OmegaConf

from .registry import BUDGETS, COMMON, EXPERIMENTS, ExperimentError, experiment

__all__ = ["BUDGETS", "COMMON", "EXPERIMENTS", "ExperimentError", "experiment",
           "list_experiments", "make_config", "run_experiment"]


def make_config(name: str, overrides: Sequence[str] = ()):
    listed = {n: keys for n, _, keys in _scan()}
    known = {**listed, **EXPERIMENTS}  # and any registered elsewhere
    if name not in known:  # said before the experiments (and torch) are imported
        raise ExperimentError(f"unknown experiment {name!r}; known: {', '.join(sorted(known))}")
    keys = listed.get(name)
    for item in overrides:  # a misspelt key, too, is said before the imports where it can be
        key = item.split("=", 1)[0].split(".")[0]
        if "=" in item and keys is not None and key not in keys:
            raise ExperimentError(
                f"experiment {name!r} has no key {key!r}; known: {', '.join(keys)}")
    _load_all()
    cfg = OmegaConf.create(EXPERIMENTS[name].defaults)
    OmegaConf.set_struct(cfg, True)
    for item in overrides:
        if "=" not in item:
            raise ExperimentError(f"override {item!r} is not key=value")
        key, value = item.split("=", 1)
        try:
            OmegaConf.update(cfg, key, yaml.safe_load(value) if value else None, merge=False)
        except Exception as e:  # omegaconf raises its own ConfigAttributeError / KeyError
            raise ExperimentError(
                f"experiment {name!r} has no key {key!r}; known: {', '.join(cfg.keys())}"
            ) from e
    value = OmegaConf.to_container(cfg, resolve=True)
    if value["budget"] not in BUDGETS:
        raise ExperimentError(f"budget must be one of {BUDGETS}, got {value['budget']!r}")
    if cfg.jobs is None:
        cfg.jobs = str(Path(cfg.out) / "jobs") if cfg.out else str(Path("reports") / "jobs")
    cfg.out = cfg.out or str(Path("reports") / name)
    return cfg


def run_experiment(name: str, overrides: Sequence[str] = ()) -> Path:
    from .runner import experiment_name

    cfg = make_config(name, overrides)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    token = experiment_name.set(name)  # names the progress bar of its training runs
    try:
        EXPERIMENTS[name](cfg, out)
    finally:
        experiment_name.reset(token)
    return out


MODULES = ("analysis", "deployment", "learning", "levers", "nash_experiments", "store_report")


def _load_all() -> None:
    # they register themselves
    from . import (  # noqa: F401
        analysis,
        deployment,
        learning,
        levers,
        nash_experiments,
        store_report,
    )


def list_experiments() -> list[tuple[str, str]]:
    """(name, first docstring line) of every experiment, read from the modules' source.

    Importing them would import torch, torchrl and matplotlib: tens of seconds on a loaded
    machine just to print names.
    """
    return sorted((name, doc) for name, doc, _ in _scan())


def _scan() -> list[tuple[str, str, list[str] | None]]:
    """(name, first docstring line, config keys or None where not literal) per experiment."""
    found = []
    for module in MODULES:
        tree = ast.parse((Path(__file__).parent / f"{module}.py").read_text())
        for node in tree.body:
            if not isinstance(node, ast.FunctionDef):
                continue
            for deco in node.decorator_list:
                if (isinstance(deco, ast.Call) and getattr(deco.func, "id", None) == "experiment"
                        and deco.args and isinstance(deco.args[0], ast.Constant)):
                    doc = (ast.get_docstring(node) or "").strip().splitlines()
                    found.append((deco.args[0].value, doc[0] if doc else "",
                                  _literal_keys(deco)))
    return found


def _literal_keys(deco: ast.Call) -> list[str] | None:
    defaults = deco.args[1] if len(deco.args) > 1 else next(
        (k.value for k in deco.keywords if k.arg == "defaults"), None)
    if defaults is None:
        return list(COMMON)
    if isinstance(defaults, ast.Dict) and all(isinstance(k, ast.Constant) for k in defaults.keys):
        return list(dict.fromkeys([*COMMON, *(k.value for k in defaults.keys)]))
    return None
