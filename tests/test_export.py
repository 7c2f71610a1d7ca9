"""emfac export: ONNX and TorchScript files per defender, policy.json, parity with the torch actor.

The reference is the run's actor as ``emfac eval`` loads it (the TensorDictModule around the
stacked per-agent MLP); the exported files are run by ONNX Runtime and ``torch.jit.load``
directly, over 10 000 observations per defender from real rollouts.
"""

import json

import numpy as np
import onnxruntime as ort
import pytest
import torch
from perimeter_defense import PerimeterDefenseEnv
from tensordict import TensorDict

from emfac.cli import main
from emfac.export import export_run, rollout_observations
from emfac.recipes import RecipeError, compose, load_run_config
from emfac.trainer import Trainer, start_run

TINY = ["env.num_envs=2", "trainer.frames_per_batch=64", "trainer.init_random_frames=64",
        "trainer.learning_starts=64", "trainer.updates_per_batch=2", "trainer.batch_size=32",
        "eval.episodes=2", "eval.num_envs=2", "eval.every_frames=0", "checkpoint.every_frames=0",
        "logger.every_frames=64", "trainer.total_frames=128", "trainer.progress=false",
        "checkpoint.save_buffer=false"]


def _train(recipe, root, extra=()):
    trainer = start_run(compose(recipe, [*TINY, f"run.root={root}", *extra]))
    trainer.train()
    return trainer.run_dir


def _per_agent():
    """Overrides for one network per defender (the paper's), whatever the default is."""
    return ["algo.share_params=false"] if "share_params" in compose("itd3_2v2").algo else []


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    return {algo: _train(f"{algo}_2v2", root, _per_agent()) for algo in ("itd3", "emfac")}


def _reference_actor(run_dir):
    """The actor exactly as ``emfac eval`` loads it."""
    cfg = load_run_config(run_dir)
    trainer = Trainer(cfg, run_dir)
    trainer.actor.load_state_dict(
        torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)["actor"])
    return cfg, trainer.actor


@pytest.fixture(scope="module")
def references(runs):
    """Per run: 10 000 rollout observations per defender and the torch actor's actions."""
    out = {}
    for algo, run_dir in runs.items():
        cfg, actor = _reference_actor(run_dir)
        obs = rollout_observations(cfg, actor, 10_000, seed=1)
        out[algo] = (obs, _torch_actions(actor, obs))
    return out


def _torch_actions(actor, obs):
    td = TensorDict({"defenders": TensorDict({"observation": obs}, batch_size=obs.shape[:2])},
                    batch_size=obs.shape[:1])
    with torch.no_grad():
        return actor(td).get(("defenders", "action")).numpy()


def _runner(path, fmt):
    if fmt == "onnx":
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        return lambda x: sess.run(["action"], {"observation": x})[0]
    mod = torch.jit.load(str(path))
    return lambda x: mod(torch.from_numpy(x)).detach().numpy()


@pytest.mark.parametrize("algo", ["itd3", "emfac"])
@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_exported_files_match_the_torch_actor(runs, references, algo, fmt, tmp_path):
    spec = export_run(runs[algo], fmt, tmp_path, check=0)
    obs, ref = references[algo]
    assert obs.shape == (10_000, 2, spec["observation"]["dim"])
    x = obs.numpy()
    assert len(spec["files"]) == 2
    runners = [_runner(tmp_path / f["file"], fmt) for f in spec["files"]]
    for k, run in enumerate(runners):
        got = run(x[:, k])
        assert got.shape == (10_000, 2)
        assert np.abs(got - ref[:, k]).max() <= 1e-5
        assert (np.abs(got) <= 1).all()
    # the comparison has teeth: defender 0's file is not defender 1's network
    assert np.abs(runners[0](x[:, 1]) - ref[:, 1]).max() > 1e-3
    # the actions the environment's observations lead to are not all the same
    assert ref.std() > 1e-3


def test_policy_json_matches_the_environment(runs, tmp_path):
    run_dir = runs["emfac"]
    spec = export_run(run_dir, "onnx", tmp_path, check=500)
    on_disk = json.loads((tmp_path / "policy.json").read_text())
    assert on_disk == json.loads(json.dumps(spec))
    env = PerimeterDefenseEnv(2, max_steps=40, obs_turn_rate=True)  # the recipes' game
    assert on_disk["observation"]["names"][-2:] == ["yaw_rate_over_omega_max",
                                                    "pitch_rate_over_omega_max"]
    assert on_disk["observation"]["layout"] == {
        k: [s.start, s.stop] for k, s in env.obs_layout.items()}
    assert on_disk["observation"]["dim"] == env.obs_dim == len(on_disk["observation"]["names"])
    assert on_disk["observation"]["names"][8] == "type_over_15"
    t = env.obs_layout["target"].start
    assert on_disk["observation"]["names"][t] == "target_distance"
    ckpt = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)
    assert on_disk["frames"] == ckpt["frames"] == 128
    assert on_disk["recipe"] == "emfac_2v2" and on_disk["scale"] == "2v2"
    assert [f["file"] for f in on_disk["files"]] == ["defender_0.onnx", "defender_1.onnx"]
    assert set(on_disk["action"]["per_paradigm"]) == {"missile", "acceleration", "velocity"}
    assert len(on_disk["action"]["types"]) == 16
    assert on_disk["parity"]["max_abs_diff"] <= 1e-5
    assert on_disk["env_config"] == {"max_steps": 40} or "max_steps" not in on_disk["env_config"]
    # the ONNX graph's declared input is (batch, obs_dim)
    sess = ort.InferenceSession(str(tmp_path / "defender_0.onnx"),
                                providers=["CPUExecutionProvider"])
    assert sess.get_inputs()[0].shape[1] == env.obs_dim


def test_shared_actor_exports_as_one_file(tmp_path):
    cfg = compose("itd3_2v2")
    if "share_params" not in cfg.algo:
        pytest.skip("this version has no algo.share_params")
    # with the type's one-hot: the file computes it from the observation's feature 8
    run_dir = _train("itd3_2v2", tmp_path / "runs",
                     ["algo.share_params=true", "algo.type_input=onehot"])
    spec = export_run(run_dir, "onnx", tmp_path / "out", check=0)
    assert [f["file"] for f in spec["files"]] == ["defenders.onnx"] and spec["one_file"]
    _, actor = _reference_actor(run_dir)
    obs = rollout_observations(load_run_config(run_dir), actor, 2_000, seed=2)
    ref = _torch_actions(actor, obs)
    run = _runner(tmp_path / "out" / "defenders.onnx", "onnx")
    for k in range(2):
        assert np.abs(run(obs[:, k].numpy()) - ref[:, k]).max() <= 1e-5
    assert "one-hot" in spec["normalisation"]


def test_cli_export_and_replay(runs, tmp_path):
    out = tmp_path / "ts"
    assert main(["export", str(runs["itd3"]), "--format", "torchscript", "--out", str(out),
                 "--check", "300"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["defender_0.pt", "defender_1.pt",
                                                     "policy.json"]
    page = tmp_path / "replay.html"
    assert main(["replay", str(runs["itd3"]), "--episode", "1", "--out", str(page)]) == 0
    html = page.read_text()
    assert "Plotly.newPlot" in html and "itd3_2v2" in html and "episode 1" in html


def test_scripted_recipe_has_nothing_to_export(tmp_path):
    run_dir = _train("rule_based_2v2", tmp_path / "runs")
    with pytest.raises(RecipeError, match="scripted"):
        export_run(run_dir, "onnx", tmp_path / "out", check=0)
    assert main(["export", str(run_dir)]) == 2


@pytest.mark.parametrize("command,module", [
    (["export", "{run}", "--format", "onnx", "--out", "{out}"], "onnx"),
    (["replay", "{run}", "--out", "{out}/r.html"], "plotly"),
])
def test_a_missing_extra_is_named_in_one_line(runs, tmp_path, monkeypatch, capsys, command,
                                              module):
    """Without the deploy extra the command says which extra to install and exits 2."""
    import sys

    from emfac.cli import main

    monkeypatch.setitem(sys.modules, module, None)  # `import module` now fails
    argv = [a.format(run=runs["itd3"], out=tmp_path) for a in command]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install -e '.[deploy]'" in err[0] and module in err[0]
    assert "Traceback" not in err[0]
