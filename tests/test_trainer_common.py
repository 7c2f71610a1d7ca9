"""Shared helpers for the trainer/recipe/CLI tests (no tests here)."""
from __future__ import annotations

import pytest

import emfac.envs

# tiny budgets: a few hundred frames, small nets
TINY = [
    "trainer.total_frames=128", "trainer.frames_per_batch=32", "env.num_envs=4",
    "trainer.updates_per_batch=2", "trainer.init_random_frames=32",
    "trainer.learning_starts=32", "trainer.batch_size=16", "algo.hidden=[16,16]",
    "eval.episodes=4", "eval.num_envs=4", "trainer.progress=false",
    "logger.every_frames=32", "eval.every_frames=1000000", "checkpoint.every_frames=64",
    "trainer.buffer_size=1000", "env.kwargs.max_steps=40",
]


@pytest.fixture(autouse=True)
def game(monkeypatch, tmp_path):
    """Every test runs in its own directory (runs/ lands in tmp_path) on the real game."""
    emfac.envs.set_env_class(None)
    monkeypatch.chdir(tmp_path)
    yield
