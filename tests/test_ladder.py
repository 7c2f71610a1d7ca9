"""The learning ladder's lowest rung as a test: one rate-type defender, no wind. The zero
action flies straight on, so the untrained actor almost never intercepts; a learner must
find, from reward alone, a turn command that grows with the target's relative angle."""
from __future__ import annotations

import sys
from pathlib import Path

import torch
from test_trainer_common import game  # noqa: F401

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.ladder import frames_for
from emfac.evaluate import evaluate
from emfac.recipes import compose
from emfac.trainer import Trainer, start_run

FAST = ["trainer.num_threads=1", "trainer.progress=false", "eval.episodes=32",
        "eval.num_envs=32", "eval.every_frames=1000000", "checkpoint.every_frames=1000000",
        "checkpoint.save_buffer=false"]


def test_itd3_learns_the_rate_rung():
    torch.manual_seed(0)
    cfg = compose("itd3_1v1_rate", FAST)
    untrained = evaluate(Trainer(cfg).actor, cfg)["success_rate"]
    cfg.trainer.total_frames = frames_for(cfg, 2000)
    summary = start_run(cfg).train()
    assert summary["updates"] >= 2000
    assert summary["success_rate"] >= untrained + 0.2, (summary["success_rate"], untrained)


def test_the_peer_benchmark_writes_its_table_into_its_docs_block(tmp_path):
    from benchmarks.peers import table, write_docs

    row = {"side": "x", "seed": 0, "steps": 100, "updates": 50, "wall_s": 10.0,
           "episodes": 2, "return_mean": -150.4, "return_std": 3.2}
    text = table([row])
    assert "| x | 0 | 100 | 50 | 10 | 10.0 | 5.0 | -150 ± 3 |" in text
    doc = tmp_path / "performance.md"
    doc.write_text("a\n<!-- peers:pendulum_sb3 -->\nold\n<!-- /peers:pendulum_sb3 -->\nb\n")
    write_docs(text, doc)
    assert doc.read_text() == ("a\n<!-- peers:pendulum_sb3 -->\n" + text
                               + "<!-- /peers:pendulum_sb3 -->\nb\n")
