"""What a result records of its code, and what the store does with a tree that differs from
its commit."""
import subprocess
from pathlib import Path

import pytest

from emfac.experiments import ExperimentError, runner
from emfac.experiments.job_store import CODE_PATHS, Job, code_changes, code_status
from emfac.experiments.store_tables import _runs


def _git(root: Path, *args):
    subprocess.run(["git", *args], cwd=root, check=True, capture_output=True)


@pytest.fixture
def repo(tmp_path):
    """A commit with one file under each kind of path: code and not code."""
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "config", "user.email", "t@t")
    _git(tmp_path, "config", "user.name", "t")
    (tmp_path / "emfac").mkdir()
    (tmp_path / "emfac" / "a.py").write_text("x = 1\n")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "r.md").write_text("text\n")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "start")
    return tmp_path


def test_a_committed_tree_and_a_changed_doc_are_clean_code(repo):
    assert "emfac" in CODE_PATHS and "docs" not in CODE_PATHS
    assert code_changes(repo) == {"files": [], "sha1": None}
    (repo / "docs" / "r.md").write_text("other text\n")
    assert code_changes(repo) == {"files": [], "sha1": None}


def test_a_changed_or_new_code_file_is_listed_and_hashed_by_its_content(repo):
    (repo / "emfac" / "a.py").write_text("x = 2\n")
    first = code_changes(repo)
    assert first["files"] == ["emfac/a.py"] and len(first["sha1"]) == 40
    (repo / "emfac" / "a.py").write_text("x = 3\n")
    assert code_changes(repo)["sha1"] != first["sha1"]  # another diff, another hash
    (repo / "emfac" / "a.py").write_text("x = 1\n")
    (repo / "emfac" / "new.py").write_text("y = 1\n")  # untracked: imported all the same
    new = code_changes(repo)
    assert new["files"] == ["emfac/new.py"]
    (repo / "emfac" / "new.py").write_text("y = 2\n")
    assert code_changes(repo)["sha1"] != new["sha1"]


@pytest.mark.parametrize("prov, status", [
    ({"commit": "abc", "dirty": True, "code_changes": {"files": [], "sha1": None}}, "clean"),
    ({"commit": "abc", "dirty": False, "code_changes": {"files": ["emfac/a.py"],
                                                        "sha1": "f" * 40}}, "dirty"),
    ({"commit": "abc", "dirty": True}, "dirty"),   # stored before the code diff was recorded
    ({"commit": "abc", "dirty": False}, "clean"),
    ({"adopted": "a legacy result"}, "unrecorded"),
    ({"commit": None, "dirty": False}, "unrecorded"),
])
def test_code_status_of_a_result(prov, status):
    assert code_status({"provenance": prov}) == status


def test_the_runs_cell_counts_what_is_not_from_its_commit():
    rows = [{"code": c} for c in ("clean", "dirty", "unrecorded", "dirty")]
    assert _runs(rows) == "4 (2 dirty, 1 code unrecorded)"
    assert _runs(rows[:1]) == "1"


def test_a_dirty_tree_trains_nothing_unless_allowed(tmp_path, monkeypatch):
    changed = {"files": ["emfac/trainer.py"], "sha1": "0" * 40}
    monkeypatch.setattr(runner, "code_changes", lambda: changed)
    job = Job("j", "itd3_2v2", ("trainer.total_frames=8",))
    with pytest.raises(ExperimentError, match="emfac/trainer.py.*allow_dirty=true"):
        runner.run_jobs([job], tmp_path / "jobs", workers=1, progress=False)
    assert not list((tmp_path / "jobs").glob("*.json"))
    # nothing to train: what the store holds is drawn from any tree
    assert runner.run_jobs([job], tmp_path / "jobs", train=False, progress=False) == []


def test_clean_only_draws_no_result_whose_code_is_not_its_commits(tmp_path):
    import json

    from emfac.experiments.job_store import make_job, training_config

    store = tmp_path / "jobs"
    store.mkdir()
    overrides = ("trainer.total_frames=8", "seed=0")
    job = make_job("itd3_2v2", 0, overrides)
    config = training_config("itd3_2v2", overrides)
    (store / f"{job.key}.json").write_text(json.dumps(  # adopted: its code is unrecorded
        {"key": job.key, "recipe": "itd3_2v2", "seed": 0, "overrides": list(overrides),
         "config": config, "provenance": {"adopted": "a legacy result"}}))
    drawn = runner.run_jobs([job], store, train=False, progress=False)
    assert [r["key"] for r in drawn] == [job.key]
    assert runner.run_jobs([job], store, train=False, progress=False, clean_only=True) == []
