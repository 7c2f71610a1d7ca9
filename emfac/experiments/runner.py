"""Independent training jobs (algorithm x scale x seed) run by a launcher, resumable.

A job's result is ``<store>/<key>.json`` (the run's ``summary.json`` plus its metrics rows;
the run folders are under ``<store>/runs/``); a job whose result file exists is not run again,
so an interrupted experiment resumes its finished runs instead of redoing them, and
experiments that share a store share the runs they both need. ``launcher=local`` runs the
jobs in a pool of
processes sized to the machine (one torch thread each); ``launcher=ray`` runs each job as a
Ray task (Ray starts itself on this machine, or joins a cluster through ``RAY_ADDRESS``).
"""

from __future__ import annotations

import csv
import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from emfac.trainer import atomic_write


@dataclass(frozen=True)
class Job:
    """One training run: ``emfac train <recipe> <overrides...>``."""

    key: str
    recipe: str
    overrides: tuple[str, ...] = ()
    tags: dict = field(default_factory=dict, hash=False, compare=False)


def run_job(job: Job, runs_root: str) -> dict:
    """Train one job to the end and return its summary with its metrics rows (a new process)."""
    import torch

    from emfac.recipes import compose
    from emfac.trainer import start_run

    torch.set_num_threads(1)
    overrides = [*job.overrides, f"run.root={runs_root}", "trainer.progress=false"]
    trainer = start_run(compose(job.recipe, overrides))
    summary = trainer.train()
    with open(Path(summary["run_dir"]) / "metrics.csv", newline="") as f:
        rows = [{k: _num(v) for k, v in r.items()} for r in csv.DictReader(f)]
    return {**summary, "key": job.key, "tags": job.tags, "curve": rows}


def _num(v):
    if v in ("", None):
        return None
    try:
        return float(v)
    except ValueError:
        return v


def default_workers() -> int:
    return max(1, (os.cpu_count() or 1))


def run_jobs(jobs: list[Job], store_dir: Path, launcher: str = "local",
             workers: int | None = None, progress: bool = True, desc: str = "runs") -> list[dict]:
    """Run what is not finished yet; return every job's result, in the order of ``jobs``."""
    from tqdm import tqdm

    store_dir = Path(store_dir)
    store_dir.mkdir(parents=True, exist_ok=True)
    runs_root = str(store_dir / "runs")
    todo = list({j.key: j for j in jobs if not (store_dir / f"{j.key}.json").exists()}.values())
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), unit="run", desc=desc,
               disable=not progress)

    def store(result):
        atomic_write(store_dir / f"{result['key']}.json", json.dumps(result) + "\n")
        bar.update(1)

    try:
        if not todo:
            pass
        elif launcher == "ray":
            _run_ray(todo, runs_root, store)
        elif launcher == "local":
            workers = workers or default_workers()
            if workers == 1:
                for job in todo:
                    store(run_job(job, runs_root))
            else:
                with ProcessPoolExecutor(workers) as pool:
                    futures = [pool.submit(run_job, j, runs_root) for j in todo]
                    for f in as_completed(futures):
                        store(f.result())
        else:
            raise ValueError(f"unknown launcher {launcher!r}; known: local, ray")
    finally:
        bar.close()
    return [json.loads((store_dir / f"{j.key}.json").read_text()) for j in jobs]


def _run_ray(jobs: list[Job], runs_root: str, store) -> None:
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the optional extra
        raise RuntimeError("launcher=ray needs Ray: pip install -e '.[ray]'") from e
    started_here = not ray.is_initialized()
    if started_here:
        # joins RAY_ADDRESS's cluster when set, else starts Ray on this machine
        ray.init(address=os.environ.get("RAY_ADDRESS"), include_dashboard=False,
                 log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(run_job)
        pending = {remote.remote(j, os.path.abspath(runs_root)): j for j in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                pending.pop(ref)
                store(ray.get(ref))
    finally:
        if started_here:
            ray.shutdown()
