"""The job store: what a job is (its resolved training configuration and its key), what the
store holds for it (fresh, stale or missing), and the provenance a result records.

A job's identity is a hash of the resolved configuration's keys that change what is trained
(``training_config``), not of how its overrides are spelt; a stored result whose recorded
configuration differs from what its job resolves to now is *stale* and is never reused.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import os
import platform
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from emfac.recipes import flatten


@dataclass(frozen=True)
class Job:
    """One training run: ``emfac train <recipe> <overrides...>``.

    ``key`` names its result in the store; :func:`make_job` makes it from the resolved
    configuration, so two spellings of one configuration are one job. ``legacy_key`` is where
    a result stored before results recorded their configuration would be (the old key, a
    hash of the override spelling); such a result is *legacy*: drawn only with
    ``legacy=true``, and labelled.
    """

    key: str
    recipe: str
    overrides: tuple[str, ...] = ()
    tags: dict = field(default_factory=dict, hash=False, compare=False)
    legacy_key: str | None = field(default=None, compare=False)


def training_config(recipe: str, overrides=()) -> dict:
    """The resolved configuration of ``emfac train recipe overrides...`` (a copy; see
    :func:`_training_config`)."""
    return dict(_training_config(recipe, tuple(overrides)))


@functools.lru_cache(maxsize=4096)
def _training_config(recipe: str, overrides: tuple) -> dict:
    """The resolved configuration of ``emfac train recipe overrides...``, flattened to dotted
    keys, without the keys that change only where a run lives and what it prints."""
    from omegaconf import OmegaConf

    from emfac.recipes import compose

    flat = flatten(OmegaConf.to_container(compose(recipe, list(overrides)), resolve=True))
    return _trained(flat)


# Keys added to the recipes after results were stored, each with the value that trains what
# was trained before the key existed. At that value a key is left out of a job's identity, so
# adding an option (a new lever) neither renames nor stales the stored results; a job that
# sets it to anything else is another job. A key's entry stays when its default changes later.
ADDED_KEYS: dict[str, object] = {
    "env.kwargs.reward_proximity": 0.0, "env.kwargs.proximity_margin": 2.0,
    "trainer.n_step": 1, "algo.exploration_noise_by_control": None,
    "trainer.precision": "float32", "trainer.replay_obs_dtype": "float32",
    "trainer.agent_rows": None,
}


def _trained(flat: dict) -> dict:
    """The keys of a flattened run configuration that change what is trained, with the
    perimeter game's ``env.kwargs`` completed by the game's own defaults (a field left out is
    the game's default: the same game either way), and without the ``ADDED_KEYS`` that are at
    their original value."""
    out = {k: v for k, v in flat.items() if not k.startswith(_PLACE_KEYS)}
    if out.get("env.name") == "perimeter_defense":
        import dataclasses

        from perimeter_defense import GameConfig

        for f in dataclasses.fields(GameConfig):
            out.setdefault(f"env.kwargs.{f.name}", json.loads(json.dumps(f.default)))
    # after the game's defaults: a field added to the game is an added key too
    for key, original in ADDED_KEYS.items():
        if out.get(key, original) == original:
            out.pop(key, None)
    return out


def config_digest(config: dict) -> str:
    """8 hex digits of the canonical JSON of a :func:`training_config`."""

    text = json.dumps(config, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:8]


def make_job(recipe: str, seed: int, overrides=(), tags=None, legacy_key=None) -> Job:
    """The job of ``recipe`` under ``overrides``, keyed ``<recipe>-s<seed>-c<digest>`` by its
    resolved training configuration."""
    digest = config_digest(training_config(recipe, overrides))
    return Job(key=f"{recipe}-s{seed}-c{digest}", recipe=recipe, overrides=tuple(overrides),
               tags=dict(tags or {}), legacy_key=legacy_key)


def _result(summary: dict, job: Job, config: dict, prov: dict, store_dir: Path) -> dict:
    """The stored result: the summary, the metrics rows, the resolved training configuration,
    where and with what it was trained, and its run folder relative to the store."""
    run_dir = Path(summary["run_dir"])
    with open(run_dir / "metrics.csv", newline="") as f:
        rows = [{k: _num(v) for k, v in r.items()} for r in csv.DictReader(f)]
    rel = os.path.relpath(run_dir.resolve(), Path(store_dir).resolve())
    return {**summary, "run_dir": rel, "key": job.key, "tags": job.tags,
            "overrides": list(job.overrides), "config": config, "provenance": prov,
            "curve": rows}


# what a run's code is: the package, the game, the recipes and the install
CODE_PATHS = ("emfac", "envs", "recipes", "pyproject.toml")
_ROOT = Path(__file__).resolve().parents[2]


def _git(*args, root: Path = _ROOT) -> str:
    try:
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                              check=False, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def code_changes(root: Path = _ROOT) -> dict:
    """How the tree's code (``CODE_PATHS``) differs from its commit: ``{"files": [...],
    "sha1": ...}``, the files changed or not yet tracked (ignored ones aside) and a hash of
    the diff with the untracked files' contents; ``{"files": [], "sha1": None}`` when it is
    the commit's. A checkout without git reads as unchanged (its ``commit`` is None)."""
    changed = _git("diff", "--name-only", "HEAD", "--", *CODE_PATHS, root=root).splitlines()
    untracked = _git("ls-files", "--others", "--exclude-standard", "--", *CODE_PATHS,
                     root=root).splitlines()
    files = sorted({*changed, *untracked} - {""})
    if not files:
        return {"files": [], "sha1": None}
    digest = hashlib.sha1(_git("diff", "HEAD", "--binary", "--", *CODE_PATHS,
                               root=root).encode())
    for name in sorted(set(untracked) - {""}):
        digest.update(name.encode() + b"\0" + (root / name).read_bytes())
    return {"files": files, "sha1": digest.hexdigest()}


def code_status(result: dict) -> str:
    """``clean`` (trained from its recorded commit), ``dirty`` (from a tree whose code differed
    from it; results stored before the code diff was recorded count when any tracked file
    differed, their ``dirty`` then being the whole tree's) or ``unrecorded`` (adopted or added by hand: the code version is not known)."""
    prov = result.get("provenance") or {}
    if "adopted" in prov or "added_from" in prov or not prov.get("commit"):
        return "unrecorded"
    if "code_changes" in prov:
        return "dirty" if prov["code_changes"]["files"] else "clean"
    return "dirty" if prov.get("dirty") else "clean"


def provenance() -> dict:
    """The code version (the commit, and how the tree's code differs from it), the library
    versions and the machine of a run (this process)."""

    import tensordict
    import torch
    import torchrl

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    changes = code_changes()
    return {
        "commit": _git("rev-parse", "HEAD") or None,
        # the code, not the tree: the job store's own result files change as a grid runs
        "dirty": bool(changes["files"]),
        "code_changes": changes,
        "torch": torch.__version__, "torchrl": torchrl.__version__,
        "tensordict": tensordict.__version__, "python": platform.python_version(),
        "cpu": cpu, "cores": os.cpu_count(), "threads": torch.get_num_threads(),
        "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }


# where a run lives (its folder, its device), what it prints, and in what order it does the
# same arithmetic (the twin critics in one vmap or one after the other, f_att's pairs eager or
# in compiled kernels, the losses eager or compiled, the masked rows run or skipped: equal
# within float rounding, as on another CPU):
# no effect on what it trains. (A job runs on one torch thread, set outside its config, so an
# added run must say trainer.num_threads=1.)
_PLACE_KEYS = ("run.", "trainer.progress", "checkpoint.save_buffer", "trainer.num_threads",
               "trainer.device", "trainer.compile", "trainer.live_rows", "algo.vmap_critics",
               "algo.emfac.pair_kernels")


def config_difference(job: Job, run_cfg: dict) -> dict:
    """``{key: (job's value, run's value)}`` over the keys that change what a run trains."""
    return _differences(training_config(job.recipe, job.overrides), _trained(flatten(run_cfg)))


def add_runs(jobs: list[Job], store_dir: Path, run_dirs) -> list[str]:
    """Store finished ``emfac train`` runs as the results of the jobs they are.

    A run is a job's when its ``config.yaml`` equals the job's composed configuration on every
    key that changes what is trained (all but ``run.*``, ``trainer.progress``,
    ``checkpoint.save_buffer``), it ran on one torch thread (``trainer.num_threads=1``, as
    jobs do: the thread count changes the floating-point sums) and it finished (its
    ``summary.json`` has the job's frames). Its folder stays where it is. A job the store
    already holds is left as it is. Returns the keys added; raises ``ValueError`` naming the
    differing keys when a run is none of the jobs.
    """
    import yaml

    from emfac.run_files import atomic_write

    store_dir = Path(store_dir)
    store_dir.mkdir(parents=True, exist_ok=True)
    added = []
    for run_dir in map(Path, run_dirs):
        if not (run_dir / "summary.json").exists() or not (run_dir / "config.yaml").exists():
            raise ValueError(f"{run_dir}: not a finished run (no summary.json or config.yaml)")
        run_cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
        summary = json.loads((run_dir / "summary.json").read_text())
        threads = (run_cfg.get("trainer") or {}).get("num_threads")
        if threads != 1:
            raise ValueError(f"{run_dir}: trained with trainer.num_threads={threads}; "
                             f"job runs use 1")
        same = [j for j in jobs if j.recipe == run_cfg.get("recipe")
                and j.tags.get("seed") == run_cfg.get("seed")]
        if not same:
            raise ValueError(f"{run_dir}: no job of recipe {run_cfg.get('recipe')!r} and seed "
                             f"{run_cfg.get('seed')} in this experiment")
        diffs = [(config_difference(j, run_cfg), j) for j in same]
        diff, job = min(diffs, key=lambda d: len(d[0]))
        if diff:
            listed = "; ".join(f"{k}: job {a!r}, run {b!r}" for k, (a, b) in diff.items())
            raise ValueError(f"{run_dir}: differs from job {job.key}: {listed}")
        if summary.get("frames") != run_cfg["trainer"]["total_frames"]:
            raise ValueError(f"{run_dir}: stopped at {summary.get('frames')} of "
                             f"{run_cfg['trainer']['total_frames']} frames")
        target = store_dir / f"{job.key}.json"
        if not target.exists():
            summary["run_dir"] = str(run_dir.resolve())
            config = _trained(flatten(run_cfg))
            prov = {**provenance(), "added_from": "add_runs (trained by hand; the code "
                    "version is the one that stored it)"}
            atomic_write(target, json.dumps(_result(summary, job, config, prov, store_dir))
                         + "\n")
            added.append(job.key)
    return added


def stored_difference(want: dict, stored: dict) -> dict:
    """``{key: (want's value, stored value)}`` between a job's :func:`training_config` and a
    stored result's recorded configuration, over the keys that count now (a stored
    configuration may hold a key that has since joined ``_PLACE_KEYS``)."""
    return _differences(want, _trained(stored))


def _differences(want: dict, have: dict) -> dict:
    keys = sorted(set(want) | set(have))
    return {k: (want.get(k, "<absent>"), have.get(k, "<absent>")) for k in keys
            if want.get(k, "<absent>") != have.get(k, "<absent>")}


def _describe(diff: dict, most: int = 4) -> str:
    parts = [f"{k}: job {a!r}, stored {b!r}" for k, (a, b) in list(diff.items())[:most]]
    more = f" and {len(diff) - most} more" if len(diff) > most else ""
    return "; ".join(parts) + more


def lookup(job: Job, store_dir: Path) -> tuple[str, dict | None, str]:
    """What the store holds for ``job``: ``(status, result, reason)``.

    - ``fresh``: a result whose recorded configuration is the job's;
    - ``stale``: a result under the job's key whose configuration differs (edited by hand),
      or, when the job has none, a result of the same recipe and seed trained with another
      configuration (a default changed since); the reason names the differing keys;
    - ``legacy``: a result stored before results recorded their configuration, under the
      job's ``legacy_key``. A legacy result of the recipe and seed whose run folder still
      holds a ``config.yaml`` with the job's configuration is upgraded to a fresh result
      (recorded as adopted);
    - ``missing``: nothing.
    """
    store_dir = Path(store_dir)
    want = training_config(job.recipe, job.overrides)
    path = store_dir / f"{job.key}.json"
    if path.exists():
        result = json.loads(path.read_text())
        have = result.get("config")
        if have is None:
            return "legacy", result, "stored without its configuration"
        diff = stored_difference(want, have)
        return ("fresh", result, "") if not diff else ("stale", result, _describe(diff))
    prefix = job.key.rsplit("-c", 1)[0]
    # a legacy result (no configuration recorded) of this recipe and seed whose run folder
    # shows the job's configuration, however it was spelt, is adopted
    for other in sorted(store_dir.glob(f"{prefix}-*.json")):
        if other.stem[len(prefix) + 1:].startswith("c"):
            continue
        upgraded = _adopt(json.loads(other.read_text()), job, store_dir, want, other)
        if upgraded is not None:
            return "fresh", upgraded, ""
    if job.legacy_key and (store_dir / f"{job.legacy_key}.json").exists():
        result = json.loads((store_dir / f"{job.legacy_key}.json").read_text())
        return "legacy", result, "stored before results recorded their configuration"
    # stored under another key: the job's configuration, keyed when its key held a key that
    # no longer counts (a _PLACE_KEYS entry), is the job's and moves to the job's key; the
    # same recipe and overrides with another configuration were trained before a default
    # changed
    stale = None
    for other in sorted(store_dir.glob(f"{prefix}-c*.json")):
        stored = json.loads(other.read_text())
        if stored.get("config") is None or stored.get("recipe") != job.recipe:
            continue
        diff = stored_difference(want, stored["config"])
        if not diff:
            return "fresh", _rekey(stored, job, other, path), ""
        if stale is None and tuple(stored.get("overrides", ())) == tuple(job.overrides):
            stale = ("stale", None, f"{other.stem}: {_describe(diff)}")
    return stale or ("missing", None, "")


def _rekey(result: dict, job: Job, source: Path, target: Path) -> dict:
    """``result`` (stored at ``source``) stored under ``job``'s key at ``target``; its recorded
    configuration stays as it was trained."""
    from emfac.run_files import atomic_write

    moved = {**result, "key": job.key}
    atomic_write(target, json.dumps(moved) + "\n")
    source.unlink()
    return moved


def _adopt(result: dict, job: Job, store_dir: Path, want: dict, source: Path) -> dict | None:
    """A legacy result whose run folder's ``config.yaml`` is the job's configuration, stored
    as a fresh result under the job's key (the legacy file goes); None where it cannot be."""
    from emfac.run_files import atomic_write

    given = Path(result.get("run_dir") or "-")
    # relative to the store, as given (legacy paths: absolute or relative to where the
    # experiment ran), or the same folder under this store's runs/
    places = [store_dir / given, given, store_dir / "runs" / Path(*given.parts[-2:])]
    run_dir = next((p for p in places if (p / "config.yaml").exists()), None)
    if run_dir is None:
        return None
    from omegaconf import OmegaConf

    from emfac.recipes import load_run_config

    # the run as the project reads it back: keys added since default as they did then
    run_cfg = OmegaConf.to_container(load_run_config(run_dir), resolve=True)
    have = _trained(flatten(run_cfg))
    if _differences(want, have):
        return None
    prov = {"adopted": "a legacy result; its configuration is its run folder's config.yaml, "
                       "its code version unrecorded"}
    rel = os.path.relpath(run_dir.resolve(), store_dir.resolve())
    upgraded = {**result, "run_dir": rel, "key": job.key, "overrides": list(job.overrides),
                "config": have, "provenance": prov}
    atomic_write(store_dir / f"{job.key}.json", json.dumps(upgraded) + "\n")
    source.unlink()
    return upgraded


def _num(v):
    if v in ("", None):
        return None
    try:
        return float(v)
    except ValueError:
        return v


def clean_store(store_dir: Path, everything: bool = False, dry_run: bool = False) -> int:
    """Remove a job store's run folders (``everything``: the whole store); 0, or 2 if absent.

    The ``<key>.json`` results are what experiments read, so without ``everything`` every
    experiment still reuses its finished runs.
    """
    store_dir = Path(store_dir)
    if not store_dir.is_dir():
        print(f"emfac: error: {store_dir}: no job store here", flush=True)
        return 2
    target = store_dir if everything else store_dir / "runs"
    size = sum(f.stat().st_size for f in target.rglob("*") if f.is_file()) if target.exists() else 0
    verb = "would remove" if dry_run else "removed"
    if not dry_run and target.exists():
        shutil.rmtree(target)
    kept = "" if everything else (
        f" (kept the {len(list(store_dir.glob('*.json')))} finished results)")
    print(f"{verb} {target} ({size / 1e6:.1f} MB){kept}")
    return 0
