"""What a person meets around a training run: Ctrl-C, damaged files, typos, disk, feedback.

The signal and timing tests drive the installed ``emfac`` console script in a subprocess,
as a terminal would.
"""
import csv
import functools
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from test_trainer_common import TINY, game  # noqa: F401

from emfac.cli import main
from emfac.recipes import compose
from emfac.run_files import BufferChunks
from emfac.trainer import start_run

EMFAC = str(Path(sys.executable).parent / "emfac")
# a run that would take minutes: it is still training when the signal comes
LONG = [
    "trainer.total_frames=200000", "trainer.frames_per_batch=256", "env.num_envs=8",
    # 384: not a multiple of frames_per_batch, the case torchrl warns about
    "trainer.updates_per_batch=4", "trainer.init_random_frames=384",
    "trainer.learning_starts=256", "trainer.batch_size=32", "algo.hidden=[16,16]",
    "eval.episodes=4", "eval.num_envs=4", "eval.every_frames=1024", "logger.every_frames=512",
    "checkpoint.every_frames=1000000", "trainer.buffer_size=20000", "env.kwargs.max_steps=40",
    "trainer.num_threads=1", "trainer.progress=false",
]


def rows(run: Path):
    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def _wait_for(cond, timeout=120.0, proc=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"exited early ({proc.returncode}): {proc.stderr.read()}")
        time.sleep(0.2)
    raise AssertionError("timed out")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_signal_checkpoints_exits_130_with_one_line_and_resume_loses_no_row(tmp_path, sig):
    run = tmp_path / "runs" / "itd3_2v2" / "sig"
    proc = subprocess.Popen([EMFAC, "train", "itd3_2v2", *LONG, "run.id=sig"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # in the middle of learning: a few rows written, updates running
    _wait_for(lambda: (run / "metrics.csv").exists() and len(rows(run)) >= 3, proc=proc)
    assert not (run / "checkpoints" / "last.pt").exists()  # only the signal writes one
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert out == ""  # nor torchrl's INFO lines, which it prints to stdout
    lines = err.strip().splitlines()
    assert lines[0] == f"run dir: {run.relative_to(tmp_path)}"
    assert len(lines) == 2, err  # the interruption says one line
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert lines[1] == (f"interrupted at {ckpt['frames']} frames; resume with: "
                        f"emfac train --resume {run.relative_to(tmp_path)}")
    assert ckpt["frames"] > 0 and ckpt["updates"] > 0 and ckpt["rows"] == len(rows(run))
    assert not (run / "summary.json").exists()

    total = (ckpt["frames"] // 512 + 3) * 512
    assert main(["train", "--resume", str(run), f"trainer.total_frames={total}"]) == 0
    frames = [int(r["frames"]) for r in rows(run)]
    assert frames == list(range(512, total + 1, 512))  # none lost, none twice
    updates = [int(r["updates"]) for r in rows(run)]
    assert updates == sorted(updates) and updates[-1] > ckpt["updates"]
    assert json.loads((run / "summary.json").read_text())["frames"] == total


def test_a_second_ctrl_c_aborts_at_once_without_a_traceback(tmp_path):
    run = tmp_path / "runs" / "itd3_2v2" / "twice"
    proc = subprocess.Popen([EMFAC, "train", "itd3_2v2", *LONG, "run.id=twice"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(lambda: (run / "metrics.csv").exists() and len(rows(run)) >= 2, proc=proc)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.05)  # two signals at once are delivered as one
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    # the second signal usually lands in the update loop; if the checkpoint was quicker,
    # the run stopped the ordinary way
    assert last.startswith(("aborted at ", "interrupted at ")), err


def test_a_second_signal_ends_the_process_at_once(monkeypatch, capsys):
    from emfac.trainer import Trainer

    class Exited(BaseException):
        pass

    def _exit(code):
        raise Exited(code)

    def train(self, resume=False):
        os.kill(os.getpid(), signal.SIGINT)  # the first: stop after this update
        assert self.stop_requested
        os.kill(os.getpid(), signal.SIGINT)  # the second: now
        time.sleep(1)
        raise AssertionError("the second signal did not end the process")

    monkeypatch.setattr(Trainer, "train", train)
    monkeypatch.setattr(os, "_exit", _exit)
    try:
        with pytest.raises(Exited) as e:
            main(["train", "itd3_2v2", *TINY])
        assert e.value.args == (130,)
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("aborted at 0 frames, without a checkpoint; resume from")
        # a stopped run's process is ending: a third Ctrl-C must not land in a finalizer
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _interrupted_run():
    """A run with two checkpoints (last.pt at 128 frames, prev.pt at 64) and a buffer."""
    trainer = start_run(compose("itd3_2v2", TINY + ["run.id=r"]))
    trainer.train()
    d = trainer.run_dir / "checkpoints"
    assert torch.load(d / "prev.pt", weights_only=True)["frames"] == 64
    return trainer.run_dir, d


DAMAGE = {
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 3]),
    "garbage": lambda p: p.write_bytes(os.urandom(4096)),
    "empty": lambda p: p.write_bytes(b""),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_corrupt_last_checkpoint_falls_back_to_the_previous_one(damage, capsys):
    run, d = _interrupted_run()
    DAMAGE[damage](d / "last.pt")
    assert main(["train", "--resume", str(run), "trainer.total_frames=192", "--json"]) == 0
    err = capsys.readouterr().err
    assert f"{d / 'last.pt'} is corrupt" in err
    assert f"resuming from the previous checkpoint {d / 'prev.pt'} (64 frames)" in err
    assert "Traceback" not in err
    # the replay is rebuilt as prev.pt had it: the chunks up to 64 frames, the one of the
    # lost checkpoint (128) dropped and written again when the run gets there
    assert "refills" not in err
    assert [at for at, _ in BufferChunks(d).files()] == [64, 128, 192]
    frames = [int(r["frames"]) for r in rows(run)]
    assert frames == [32, 64, 96, 128, 160, 192]  # rows after prev.pt were rewritten
    # the damaged file was not kept as the previous checkpoint
    assert torch.load(d / "prev.pt", weights_only=True)["frames"] in (64, 128, 160)

    DAMAGE[damage](d / "last.pt")
    assert main(["eval", str(run), "eval.episodes=4"]) == 0
    out, err = capsys.readouterr()
    assert f"evaluating the previous checkpoint {d / 'prev.pt'}" in err
    assert json.loads(out)["checkpoint"] == str(d / "prev.pt")


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_nothing_usable_left_is_one_line_and_exit_2(damage, capsys):
    run, d = _interrupted_run()
    DAMAGE[damage](d / "last.pt")
    DAMAGE[damage](d / "prev.pt")
    for argv in (["train", "--resume", str(run), "trainer.total_frames=256"],
                 ["eval", str(run)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("emfac: error: ") and len(err.strip().splitlines()) == 1
        assert f"{d / 'last.pt'} is corrupt" in err and f"{d / 'prev.pt'} is corrupt" in err
        assert "no usable checkpoint is left" in err
    (d / "prev.pt").unlink()
    assert main(["eval", str(run)]) == 2
    assert "no usable checkpoint" in capsys.readouterr().err


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_corrupt_buffer_means_a_refilled_buffer_and_a_warning(damage, capsys):
    run, d = _interrupted_run()
    DAMAGE[damage](d / "buffer" / f"{128:012d}.pt")
    assert main(["train", "--resume", str(run), "trainer.total_frames=256", "--json"]) == 0
    out, err = capsys.readouterr()
    lines = [x for x in err.splitlines() if "replay buffer" in x]
    assert len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith(f"emfac: warning: a chunk in {d / 'buffer'} is unreadable")
    assert lines[0].endswith("; the replay buffer starts empty and refills")
    assert json.loads(out)["frames"] == 256


def test_each_checkpoint_saves_the_rows_collected_since_the_one_before():
    trainer = start_run(compose("itd3_2v2", [*TINY, "trainer.buffer_size=100000"]))
    trainer.train()
    d = trainer.run_dir / "checkpoints"
    chunks = BufferChunks(d).files()
    assert [at for at, _ in chunks] == [64, 128]  # one chunk per checkpoint
    second = torch.load(chunks[1][1], weights_only=True)["chunk"]
    assert second["from"]["transitions"] == 64 and second["transitions"]["n"] == 64
    # 128 frames of 2 agents; the whole 1e5 ring would be about 35 MB
    assert sum(p.stat().st_size for _, p in chunks) < 200_000
    resumed = start_run(compose("itd3_2v2", [*TINY, "trainer.buffer_size=100000"]))
    resumed.run_dir = trainer.run_dir
    resumed.load_checkpoint()
    assert len(resumed.buffer) == len(trainer.buffer) == 128


def test_a_resumed_buffer_draws_what_the_saved_one_would():
    """A ring that has wrapped (512 frames into 200): same transitions, same write position,
    the same minibatch under the same seed."""
    small = [*TINY, "trainer.buffer_size=200", "trainer.total_frames=512"]
    trainer = start_run(compose("itd3_2v2", small))
    trainer.train()
    resumed = start_run(compose("itd3_2v2", small))
    resumed.run_dir = trainer.run_dir
    resumed.load_checkpoint()
    # one chunk per 64 frames; those the ring overwrote before the previous checkpoint gone
    assert [at for at, _ in BufferChunks(trainer.run_dir / "checkpoints").files()] \
        == [256, 320, 384, 448, 512]
    a, b = trainer.buffer, resumed.buffer
    assert len(a) == len(b) == 200 and a.obs_written == b.obs_written > 200
    assert a.transitions._writer._cursor == b.transitions._writer._cursor != 0
    torch.manual_seed(3)
    x = a.sample(64)
    torch.manual_seed(3)
    y = b.sample(64)
    for key in x.keys(True, True):
        assert torch.equal(x.get(key), y.get(key)), key


def test_a_whole_buffer_file_of_a_run_from_before_the_chunks_still_resumes(capsys):
    run, d = _interrupted_run()
    trainer = start_run(compose("itd3_2v2", TINY + ["run.id=r"]))
    trainer.run_dir = run
    trainer.load_checkpoint()
    buf, saved = trainer.buffer, len(trainer.buffer)

    def filled(storage):  # the format-2 layout: the filled part of each ring
        n = len(storage)
        return {"n": n, "data": storage.get(torch.arange(n)).to_dict()}

    torch.save({"frames": 128, "buffer": {
        "format": 2, "obs_written": buf.obs_written, "obs_capacity": buf.obs_capacity,
        "capacity": buf.capacity, "frames": filled(buf.frames),
        "transitions": filled(buf.transitions.storage),
        "writer": buf.transitions.writer.state_dict()}}, d / "buffer.pt")
    BufferChunks(d).clear()
    again = start_run(compose("itd3_2v2", TINY + ["run.id=r"]))
    again.run_dir = run
    again.load_checkpoint()
    assert "refills" not in capsys.readouterr().err and len(again.buffer) == saved == 128
    assert again.buffer.transitions_written == 128
    again.save_checkpoint()  # its first chunk holds every row, and the whole file goes
    assert not (d / "buffer.pt").exists()
    (_, path), = BufferChunks(d).files()
    assert torch.load(path, weights_only=True)["chunk"]["transitions"]["n"] == 128


def test_resuming_to_fewer_frames_than_trained_is_refused(capsys):
    run, _ = _interrupted_run()
    config = (run / "config.yaml").read_text()
    assert main(["train", "--resume", str(run), "trainer.total_frames=64"]) == 2
    err = capsys.readouterr().err
    assert "has already trained 128 frames" in err and err.startswith("emfac: error:")
    assert (run / "config.yaml").read_text() == config
    assert main(["train", "--resume", str(run), "--json"]) == 0  # a finished run: says so
    assert "nothing to train, evaluating it again" in capsys.readouterr().err


def test_summary_skips_runs_without_a_summary(capsys):
    run, _ = _interrupted_run()
    unfinished = start_run(compose("itd3_2v2", TINY + ["run.id=u"])).run_dir
    assert main(["summary", str(run), str(unfinished)]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["runs"] == 1
    assert f"skipping {unfinished}: no summary.json" in err
    assert main(["summary", str(unfinished)]) == 2


@functools.cache
def _python_seconds(code: str) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True)
    return time.perf_counter() - t


@pytest.mark.parametrize("argv", [
    ["train", "itd3_5v5", "trainer.totl_frames=10"],
    ["train", "itd3_5vv5"],
    ["train", "nosuch_5v5"],
    ["train", "itd3_5v5", "algo.critic_input=lokal"],
    ["experiment", "nosuch"],
    ["experiment", "main_results", "budgte=smoke"],
    ["experiment", "--list"],
])
def test_a_typo_is_reported_before_torch_is_imported(argv, tmp_path):
    # the same interpreter importing what training needs: what the typo must not wait for
    heavy = _python_seconds("import torch, torchrl, tensordict")
    t = time.perf_counter()
    res = subprocess.run([sys.executable, "-X", "importtime", "-m", "emfac.cli", *argv],
                         capture_output=True, text=True, check=False)
    took = time.perf_counter() - t
    assert res.returncode == (0 if "--list" in argv else 2), res.stderr
    imported = {line.split("|")[-1].strip() for line in res.stderr.splitlines()
                if line.startswith("import time:")}
    assert "torch" not in imported and "torchrl" not in imported
    assert took < heavy
    if "--list" in argv:
        assert "main_results" in res.stdout and "nash_verification" in res.stdout
    else:
        said = [x for x in res.stderr.splitlines() if not x.startswith("import time:")]
        assert len(said) == 1 and said[0].startswith("emfac: error:")
    assert not (tmp_path / "runs").exists()


def test_experiment_list_matches_the_registry():
    from emfac.experiments import EXPERIMENTS, _load_all, _scan, list_experiments

    _load_all()
    assert list_experiments() == sorted(
        (n, (f.__doc__ or "").strip().splitlines()[0]) for n, f in EXPERIMENTS.items())
    for name, _, keys in _scan():  # the keys read from the source, where they are literal
        assert keys is None or keys == list(EXPERIMENTS[name].defaults)


SLOW_EXPERIMENT = """
import sys
from pathlib import Path
from emfac.experiments import experiment
from emfac.experiments.job_store import Job
from emfac.experiments.runner import run_jobs
from emfac.cli import main

TINY = {tiny!r}
LONG = {long!r}

@experiment("lifecycle_test")
def lifecycle_test(cfg, out):
    '''One short run and one that would take minutes.'''
    run_jobs([Job("short", "itd3_2v2", tuple(TINY)), Job("long", "itd3_2v2", tuple(LONG))],
             Path(cfg.jobs), launcher="local", workers=2, allow_dirty=True)

if __name__ == "__main__":  # the pool's workers start by importing this file
    sys.exit(main(["experiment", "lifecycle_test", "out={out}"]))
"""


def test_an_interrupted_experiment_stops_its_workers_and_keeps_finished_runs(tmp_path):
    script = tmp_path / "exp.py"
    script.write_text(textwrap.dedent(SLOW_EXPERIMENT).format(
        tiny=TINY, long=LONG, out=tmp_path))
    # a session of its own, like a terminal's foreground job: Ctrl-C reaches every process
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    store = tmp_path / "jobs"
    _wait_for(lambda: (store / "short.json").exists(), proc=proc)
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "interrupted: 1 of 2 training runs are finished and kept in" in err
    assert (store / "short.json").exists() and not (store / "long.json").exists()
    time.sleep(0.5)
    # no worker is left running (an exited one may linger as a zombie where init does not
    # reap, as in some containers)
    ps = subprocess.run(["ps", "-o", "stat=,args=", "-g", str(proc.pid)],
                        capture_output=True, text=True, check=False).stdout.splitlines()
    assert [x for x in ps if not x.strip().startswith("Z")] == []


def test_clean_removes_the_run_folders_and_keeps_the_results(tmp_path, capsys):
    from emfac.experiments import run_experiment

    args = ["budget=smoke", "workers=1", f"out={tmp_path / 'main'}", "algos=[itd3]"]
    run_experiment("main_results", args)
    store = tmp_path / "main" / "jobs"
    assert (store / "runs").exists()
    assert not list((store / "runs").rglob("buffer*"))  # finished job runs are never resumed
    assert main(["clean", "--jobs", str(store), "--dry-run"]) == 0
    assert "would remove" in capsys.readouterr().out and (store / "runs").exists()
    assert main(["clean", "--jobs", str(store)]) == 0
    assert "kept the 1 finished results" in capsys.readouterr().out
    assert not (store / "runs").exists() and len(list(store.glob("*.json"))) == 1
    stamp = next(store.glob("*.json")).stat().st_mtime_ns
    run_experiment("main_results", args)  # still reused
    assert next(store.glob("*.json")).stat().st_mtime_ns == stamp
    assert main(["clean", "--jobs", str(store), "--all"]) == 0
    assert not store.exists()
    assert main(["clean", "--jobs", str(store)]) == 2


def test_the_eta_is_measured_from_the_first_update_not_the_warm_up(monkeypatch, capsys):
    from types import SimpleNamespace

    from emfac import progress as tr

    clock = [0.0]
    monkeypatch.setattr(tr.time, "perf_counter", lambda: clock[0])
    run = SimpleNamespace(frames=0, wall_time=0.0, cfg=compose("itd3_2v2", TINY))
    bar = tr.Progress(run, total=10_000)

    def batch(frames, at, learning):
        run.frames, clock[0] = run.frames + frames, at
        bar.advance(frames, learning)

    batch(2000, 1.0, learning=False)  # random actions, no updates: 2000 frames/s
    assert bar.fields["eta"] == "warming up"
    batch(1000, 2.0, learning=True)  # the first batch with updates starts the clock
    batch(1000, 12.0, learning=True)  # 100 frames/s since then
    assert bar.fields["eta"].startswith("1 min 00 s left, ends ")  # 6000 frames to go
    ev = {"success_rate": 0.25, "collision_rate": 0.01, "test_reward": 3.0}
    ref = {"success_rate": 0.5, "collision_rate": 0.02, "test_reward": 20.0}
    bar.evaluated(ev, ref)
    bar.close()
    err = capsys.readouterr().err
    assert "eval at 4000 frames (0 s): success 0.250, collisions 0.0100, reward 3.00; " \
           "rule-based defence 0.500, 0.0200, 20.00" in err
    assert bar.fields["eval"] == "0.25 (rule-based 0.50)"


def test_the_end_of_a_run_is_a_short_summary_beside_the_rule_based_defence(capsys):
    assert main(["train", "itd3_2v2", *TINY]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    run = next(Path("runs/itd3_2v2").iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert len(out) == 6
    assert out[0].startswith(f"itd3_2v2 (seed 0): 128 frames, {summary['updates']} updates")
    assert out[1].startswith(f"  evaluation, 4 games: success {summary['success_rate']:.3f}")
    assert out[2].startswith("  rule-based defence, same games: success ")
    assert out[3] == f"  files:    {run}/ (summary.json, metrics.csv, config.yaml, checkpoints/)"
    assert out[4] == f"  evaluate: emfac eval {run} eval.episodes=100"
    assert out[5] == f"  go on:    emfac train --resume {run} trainer.total_frames=256"
