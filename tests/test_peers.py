"""benchmarks.peers' navigation case without its peer: the settings both sides are given, a
tiny run of this trainer's side scored by the shared VMAS evaluation, the docs block."""
import ast
from pathlib import Path

import pytest

from benchmarks import peers

ROOT = Path(__file__).resolve().parents[1]


def _benchmarl_settings() -> dict:
    """``SETTINGS`` and the other constants of benchmarks/peer_benchmarl.py, read without
    importing it (it imports BenchMARL, which lives in the peer's own environment)."""
    tree = ast.parse((ROOT / "benchmarks" / "peer_benchmarl.py").read_text())
    out = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            try:
                out[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    return out


@pytest.mark.parametrize("algo", ["iddpg", "maddpg"])
def test_navigation_recipes_match_the_benchmarl_side(algo, tmp_path):
    pytest.importorskip("vmas")
    cfg = peers.navigation_config(algo, 0, 4096, str(tmp_path))  # raises on a mismatch
    b = _benchmarl_settings()
    s, t = b["SETTINGS"], cfg.trainer
    assert (s["off_policy_n_envs_per_worker"], s["off_policy_collected_frames_per_batch"],
            s["off_policy_n_optimizer_steps"], s["off_policy_train_batch_size"],
            s["off_policy_memory_size"], s["off_policy_init_random_frames"], s["gamma"],
            s["polyak_tau"], s["lr"], b["ACTOR_LR"], s["exploration_eps_init"],
            s["exploration_eps_end"], b["HIDDEN"], b["MAX_STEPS"]) == (
        cfg.env.num_envs, t.frames_per_batch, t.updates_per_batch, t.batch_size,
        t.buffer_size, t.init_random_frames, t.gamma, t.tau, t.critic_lr, t.actor_lr,
        cfg.algo.exploration_noise, cfg.algo.exploration_noise, list(cfg.algo.hidden),
        cfg.env.kwargs.max_steps)
    # BenchMARL updates from its first collection on; no evaluation on either side
    assert t.learning_starts == s["off_policy_collected_frames_per_batch"]
    assert s["evaluation"] is False and cfg.eval.every_frames == 0
    assert s["clip_grad_val"] is None and t.max_grad_norm is None


def test_a_tiny_navigation_run_is_scored_by_the_shared_evaluation(monkeypatch):
    pytest.importorskip("vmas")
    # one collection of 8 steps and 4 updates: the settings the benchmark checks are not these
    monkeypatch.setattr(peers, "NAVIGATION_MATCHED", {})
    monkeypatch.setitem(peers.NAVIGATION_OVERRIDES, "iddpg", [
        "trainer.frames_per_batch=256", "trainer.updates_per_batch=4",
        "trainer.init_random_frames=256", "trainer.learning_starts=256"])
    r = peers.run_ours_navigation("iddpg", 0, 256, eval_episodes=2, eval_seed=7)
    assert (r["frames"], r["updates"], r["episodes"]) == (256, 4, 2)
    assert r["eval_steps"] <= 200 and r["wall_s"] > 0
    assert len(r["returns"]) == 2 and r["task"] == "vmas/navigation"


def test_write_docs_fills_only_its_own_block(tmp_path):
    doc = tmp_path / "performance.md"
    doc.write_text("a\n<!-- peers:pendulum_sb3 -->\nold\n<!-- /peers:pendulum_sb3 -->\n"
                   "<!-- peers:navigation_benchmarl -->\n<!-- /peers:navigation_benchmarl -->\n")
    peers.write_docs("new\n", doc, name="navigation_benchmarl")
    assert doc.read_text() == ("a\n<!-- peers:pendulum_sb3 -->\nold\n<!-- /peers:pendulum_sb3 "
                               "-->\n<!-- peers:navigation_benchmarl -->\nnew\n"
                               "<!-- /peers:navigation_benchmarl -->\n")
    with pytest.raises(SystemExit):
        peers.write_docs("x\n", doc, name="nowhere")


def test_the_game_case_runs_both_pipelines_on_the_same_games(monkeypatch):
    # a few updates: the stock side must really be TorchRL's MultiAgentMLP and TD3Loss
    monkeypatch.setattr(peers, "GAME_COMMON", [*peers.GAME_COMMON, "env.num_envs=8",
                                               "trainer.frames_per_batch=64",
                                               "trainer.updates_per_batch=2",
                                               "trainer.init_random_frames=64",
                                               "trainer.learning_starts=64", "trainer.batch_size=32",
                                               "eval.episodes=4", "eval.num_envs=4"])
    rows = [peers.run_game(stock, 5, 0, 128) for stock in (False, True)]
    assert [r["updates"] for r in rows] == [4, 4]  # two collections of 2 and [r["episodes"] for r in rows] == [4, 4]
    assert rows[0]["side"] != rows[1]["side"]
    text = peers.table_game(rows)
    assert text.count("| 5v5 |") == 2 and "x the stock pipeline's updates per second" in text


def test_a_peer_script_gives_its_last_json_line_or_its_error(monkeypatch, tmp_path):
    """benchmarks.peers._run_peer_script: the last output line of a peer's script is its
    result; a failing script ends the benchmark with its error output's tail."""
    import sys

    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "ok.py").write_text(
        "import os, sys\nprint('training...')\nprint('{\"threads\": \"%s\", \"args\": %d}' % "
        "(os.environ['OMP_NUM_THREADS'], len(sys.argv) - 1))\n")
    (tmp_path / "benchmarks" / "bad.py").write_text("raise RuntimeError('no vmas here')\n")
    monkeypatch.setattr(peers, "ROOT", tmp_path)
    assert peers._run_peer_script(Path(sys.executable), "ok.py", "--seed", 3) == {
        "threads": "1", "args": 2}
    with pytest.raises(SystemExit, match=r"(?s)bad.py failed \(1\).*no vmas here"):
        peers._run_peer_script(Path(sys.executable), "bad.py")


def test_the_plain_td3_floor_has_the_recipes_layer_sizes_and_rows():
    """benchmarks.td3_floor reads the layer sizes off the recipe's own actor and critics, so
    its plain update does the same arithmetic on the same rows per minibatch."""
    from benchmarks.td3_floor import sides, timed

    ours, plain, rows, actor, critic = sides("itd3_pendulum", updates=1)
    assert actor == [3, 400, 300, 1]  # Pendulum's 3 observations, the recipe's [400, 300]
    assert critic == [4, 400, 300, 1]  # observation and action
    assert rows == 256  # batch 256, one agent
    assert timed(ours, 1) > 0 and timed(plain, 1) > 0


def test_a_recorded_row_replaces_its_own_and_a_table_takes_only_its_settings(tmp_path):
    """benchmarks.peers.record / recorded: seeds run at different times make one table; a rerun
    of one side replaces its row; rows run with other settings stay out of the table."""
    from benchmarks.peers import record, recorded

    def row(side, seed, frames=300, wall=10.0):
        return {"side": side, "algo": "iddpg", "seed": seed, "frames": frames, "episodes": 4,
                "wall_s": wall}

    record("nav", row("ours", 1), tmp_path)
    record("nav", row("peer", 1), tmp_path)
    record("nav", row("ours", 0), tmp_path)
    record("nav", row("ours", 1, wall=20.0), tmp_path)  # the same side and seed, rerun
    record("nav", row("ours", 0, frames=600), tmp_path)  # another length: another table
    table = recorded("nav", row("ours", 0), tmp_path)
    assert [(r["side"], r["seed"], r["wall_s"]) for r in table] == [
        ("ours", 0, 10.0), ("peer", 1, 10.0), ("ours", 1, 20.0)]
    assert all("load1" in r for r in table)
    assert not list(tmp_path.glob("*.tmp"))


def test_a_precision_gives_this_trainer_a_side_of_its_own(tmp_path):
    pytest.importorskip("vmas")
    cfg = peers.navigation_config("iddpg", 0, 4096, str(tmp_path), precision="bfloat16")
    assert cfg.trainer.precision == "bfloat16"
    rows = [{"side": peers._ours("iddpg_navigation", p)} for p in ("float32", "bfloat16")]
    assert [r["side"] for r in rows] == ["emfac iddpg_navigation",
                                         "emfac iddpg_navigation (bfloat16)"]
    # the table's command names the precisions its rows need, and nothing for float32 alone
    assert peers._precisions(rows) == " --precisions float32 bfloat16"
    assert peers._precisions(rows[:1]) == ""
    assert peers._identity(rows[0]) != peers._identity(rows[1])  # two records, not one
