"""Independent training jobs (algorithm x scale x seed) run by a launcher, resumable.

A job's result is ``<store>/<key>.json`` (the run's ``summary.json`` plus its metrics rows;
the run folders are under ``<store>/runs/``); a job whose result file exists is not run again,
so an interrupted experiment resumes its finished runs instead of redoing them, and
experiments that share a store share the runs they both need. ``launcher=local`` runs the
jobs in a pool of
processes sized to the machine (one torch thread each); ``launcher=ray`` runs each job as a
Ray task (Ray starts itself on this machine, or joins a cluster through ``RAY_ADDRESS``).

Ctrl-C (or SIGTERM) stops the workers; the results stored so far stay, so running the same
command again trains only what is missing. A job's run lives in ``<store>/runs/<recipe>/<key>``,
and a job whose run was stopped before it finished goes on from that run's last checkpoint
(a long grid trains over several invocations), its replay rebuilt from the chunks that each
checkpoint wrote (``emfac.run_files.BufferChunks``), so a run killed outright loses only what
it did after its last checkpoint. The result lists the frames it resumed at
(``resumed_at_frames``). ``clean_store`` (``emfac clean``) removes the runs' folders.
"""

from __future__ import annotations

import contextvars
import json
import os
import shutil
import signal
import threading
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from .job_store import (
    Job,
    _result,
    code_changes,
    code_status,
    lookup,
    provenance,
    training_config,
)
from .registry import ExperimentError

# the running experiment's name (set by run_experiment): the progress bar's label
experiment_name: contextvars.ContextVar[str | None] = contextvars.ContextVar(
    "experiment_name", default=None)


class RunsInterrupted(Exception):
    """The launcher was stopped by a signal; the finished results are in the store."""


def job_run_dir(job: Job, runs_root) -> Path:
    """Where ``job`` trains: ``<runs_root>/<recipe>/<key>`` (``runs_root`` is ``<store>/runs``)."""
    return Path(runs_root) / job.recipe / job.key


def stopped_at(job: Job, store_dir) -> str | None:
    """How far an unfinished ``job`` got, for a listing of what is not trained yet: the frames
    in its run's checkpoint, from which the next run of the command goes on; None when it
    has no run with a checkpoint."""
    from emfac.errors import CheckpointError
    from emfac.run_files import has_checkpoint, read_checkpoint

    ckpt = job_run_dir(job, Path(store_dir) / "runs") / "checkpoints"
    if not has_checkpoint(ckpt):
        return None
    total = training_config(job.recipe, job.overrides)["trainer.total_frames"]
    try:
        frames = int(read_checkpoint(ckpt, doing="reading")[0]["frames"])
    except CheckpointError:
        return "its checkpoint is unreadable: it starts again"
    return (f"{frames:,} of {total:,} frames".replace(",", " ")
            + " in its checkpoint, where the same command goes on")


def run_job(job: Job, runs_root: str, in_process: bool = False) -> dict:
    """Train one job to the end and return its summary with its metrics rows.

    ``in_process``: the launcher's own process, where a signal stops the run after its
    current update (``emfac.signals.Interrupted``) instead of inside torch code.
    """
    import torch

    from emfac.recipes import compose
    from emfac.run_files import atomic_write, has_checkpoint
    from emfac.signals import stop_on_signals
    from emfac.trainer import resume_run, start_run

    torch.set_num_threads(1)
    run_dir = job_run_dir(job, runs_root)
    ckpt, resumes = run_dir / "checkpoints", run_dir / "resumed_at_frames.json"
    resume = has_checkpoint(ckpt)
    resumed_at = []
    if resume:  # a stopped run of this job: it goes on from its last checkpoint
        trainer = resume_run(run_dir)
        before = json.loads(resumes.read_text()) if resumes.exists() else []
        resumed_at = [*before, trainer.resumed_at]
        atomic_write(resumes, json.dumps(resumed_at) + "\n")
    else:
        shutil.rmtree(run_dir, ignore_errors=True)  # stopped before its first checkpoint
        trainer = start_run(compose(job.recipe, [
            *job.overrides, f"run.root={runs_root}", f"run.id={job.key}",
            "trainer.progress=false"]))
    prov = provenance()  # the code that trains it: the tree may change while it runs
    if in_process:
        with stop_on_signals(trainer):
            summary = trainer.train(resume=resume)
    else:
        summary = trainer.train(resume=resume)
    trainer.buffer_chunks.clear()  # finished: never resumed
    (ckpt / "buffer.pt").unlink(missing_ok=True)
    config = training_config(job.recipe, job.overrides)  # cfg without where it ran
    result = _result(summary, job, config, prov, Path(runs_root).parent)
    if resumed_at:
        result["resumed_at_frames"] = resumed_at
    return result


def default_workers() -> int:
    return max(1, (os.cpu_count() or 1))


def _ignore_sigint() -> None:
    # a pool worker: Ctrl-C in the terminal reaches the whole process group, and the
    # launcher, not each worker, decides what stops
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_jobs(jobs: list[Job], store_dir: Path, launcher: str = "local",
             workers: int | None = None, progress: bool = True,
             desc: str | None = None, train: bool = True, legacy: bool = False,
             allow_dirty: bool = False, clean_only: bool = False) -> list[dict]:
    """Run what is not finished yet; return every job's result, in the order of ``jobs``.

    A job is finished when the store holds a fresh result for it (:func:`lookup`); a stale
    one is never drawn and is trained again. ``legacy=True`` draws legacy results (marked
    ``"legacy": true``) instead of training their jobs. A job is trained only from a tree
    whose code is its commit's (:func:`~emfac.experiments.job_store.code_changes`): otherwise
    an ``ExperimentError`` names the changed files, unless ``allow_dirty`` (the results
    record the diff's hash and files, and every table that draws them marks them).
    ``clean_only`` draws only the results trained from their recorded commit's code and
    trains the others again, each replacing the result under its key.
    ``train=False`` runs nothing and
    returns the results it may draw (still in the order of ``jobs``): a report of the part of
    a grid trained so far.

    On SIGINT/SIGTERM the workers are stopped and ``RunsInterrupted`` says how many results
    the store holds.
    """
    from tqdm import tqdm

    from emfac.run_files import atomic_write
    from emfac.signals import Interrupted

    store_dir = Path(store_dir)
    store_dir.mkdir(parents=True, exist_ok=True)
    runs_root = str(store_dir / "runs")
    found = {j.key: lookup(j, store_dir) for j in jobs}

    def drawn(key):
        status, result, _ = found[key]
        if status == "fresh":
            return None if clean_only and code_status(result) != "clean" else result
        if status == "legacy" and legacy:
            return {**result, "key": key, "legacy": True}
        return None

    if not train:
        return [r for r in (drawn(j.key) for j in jobs) if r is not None]
    todo = list({j.key: j for j in jobs if drawn(j.key) is None}.values())
    if todo and not allow_dirty:
        changed = code_changes()["files"]
        if changed:
            shown = ", ".join(changed[:6]) + (f" and {len(changed) - 6} more"
                                               if len(changed) > 6 else "")
            raise ExperimentError(
                f"{len(todo)} runs to train, and the code differs from its commit in {shown}: "
                f"commit it, or pass allow_dirty=true to train from this tree anyway (each "
                f"result records the diff and is marked in every table that draws it)")
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), unit="run",
               desc=desc or experiment_name.get() or "runs", disable=not progress)

    def store(result):
        atomic_write(store_dir / f"{result['key']}.json", json.dumps(result) + "\n")
        bar.update(1)

    def interrupted():
        have = sum((store_dir / f"{j.key}.json").exists() for j in jobs)  # trained or drawn
        return RunsInterrupted(f"{have} of {len(jobs)} training runs are finished and kept "
                               f"in {store_dir}")

    try:
        with _sigterm_as_interrupt():
            if not todo:
                pass
            elif launcher == "ray":
                _run_ray(todo, runs_root, store)
            elif launcher == "local":
                workers = workers or default_workers()
                if workers == 1:
                    for job in todo:
                        store(run_job(job, runs_root, in_process=True))
                else:
                    _run_pool(todo, runs_root, store, workers)
            else:
                raise ValueError(f"unknown launcher {launcher!r}; known: local, ray")
    except (KeyboardInterrupt, Interrupted):
        raise interrupted() from None
    finally:
        bar.close()
    return [drawn(j.key) or json.loads((store_dir / f"{j.key}.json").read_text())
            for j in jobs]


class _sigterm_as_interrupt:
    """SIGTERM raises KeyboardInterrupt in the main thread, so both stop the same way."""

    def __enter__(self):
        self.old = None
        if threading.current_thread() is threading.main_thread():
            self.old = signal.signal(signal.SIGTERM, _raise_interrupt)

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _run_pool(jobs: list[Job], runs_root: str, store, workers: int) -> None:
    pool = ProcessPoolExecutor(workers, initializer=_ignore_sigint)
    try:
        futures = [pool.submit(run_job, j, runs_root) for j in jobs]
        for f in as_completed(futures):
            store(f.result())
    except BaseException:
        # shutdown() alone waits for the running jobs, which may take an hour
        for proc in list((pool._processes or {}).values()):
            proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_ray(jobs: list[Job], runs_root: str, store) -> None:
    from emfac.extras import require

    ray = require("ray", "launcher=ray")
    started_here = not ray.is_initialized()
    if started_here:
        # joins RAY_ADDRESS's cluster when set, else starts Ray on this machine
        ray.init(address=os.environ.get("RAY_ADDRESS"), include_dashboard=False,
                 log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(run_job)
        pending = {remote.remote(j, os.path.abspath(runs_root)): j for j in jobs}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    pending.pop(ref)
                    store(ray.get(ref))
        except BaseException:
            for ref in pending:  # on a cluster shutdown() below would not stop them
                ray.cancel(ref, force=True)
            raise
    finally:
        if started_here:
            ray.shutdown()
