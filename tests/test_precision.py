"""trainer.precision, trainer.replay_obs_dtype and the memory check before allocation."""
import pytest
import torch
from test_trainer_common import TINY, game  # noqa: F401

import emfac.memory
import emfac.precision
import emfac.trainer
from emfac.cli import main
from emfac.recipes import compose
from emfac.trainer import Trainer


def _filled(recipe, extra=()):
    tr = Trainer(compose(recipe, [*TINY, *extra]))
    with torch.no_grad():
        tr.buffer.extend(tr.env.rollout(8, tr.explore, break_when_any_done=False))
    return tr


@pytest.mark.parametrize("bad", ["float16", "fp8", "double"])
def test_an_unknown_precision_is_one_line_and_exit_2_before_any_run_dir(bad, tmp_path, capsys):
    assert main(["train", "itd3_2v2", *TINY, f"trainer.precision={bad}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trainer.precision must be one of float32, bfloat16" in err[0]
    assert not (tmp_path / "runs").exists()


def test_bfloat16_without_native_matmuls_says_so_and_runs_float32(monkeypatch, capsys):
    monkeypatch.setattr(emfac.precision, "native_bfloat16", lambda device: False)
    tr = Trainer(compose("itd3_2v2", [*TINY, "trainer.precision=bfloat16"]))
    err = capsys.readouterr().err
    assert "no native bfloat16 matmuls" in err and "running float32" in err
    assert tr.precision == torch.float32
    assert tr.cfg.trainer.precision == "float32"  # the run's config.yaml says what ran


@pytest.mark.parametrize("recipe", ["itd3_3v3", "emfac_3v3"])
def test_a_bfloat16_update_multiplies_in_bfloat16_and_keeps_float32_everywhere_else(
        recipe, monkeypatch):
    """Hidden layers run in bfloat16; every output layer (Q-values, actions, scores), every
    loss, weight, gradient and optimiser moment stays float32; the losses are those of the
    float32 update on the same weights and minibatch to within bfloat16's rounding."""
    monkeypatch.setattr(emfac.precision, "native_bfloat16", lambda device: True)
    tr = _filled(recipe, ["trainer.precision=bfloat16", "algo.hidden=[64,64]"])
    assert tr.precision == torch.bfloat16
    batch = tr.buffer.sample()
    ref = Trainer(compose(recipe, [*TINY, "algo.hidden=[64,64]"]))
    ref.learner.load_state_dict(tr.learner.state_dict())
    ref.actor.load_state_dict(tr.actor.state_dict())
    from emfac.modules.mlp import PerAgentLinear

    dtypes = {"output": set(), "hidden": set()}

    def record(module, args, out):
        if isinstance(module, PerAgentLinear | torch.nn.Linear):
            output = (getattr(module, "float32_output", False)
                      or isinstance(module, emfac.precision.Float32Output))
            dtypes["output" if output else "hidden"].add(out.dtype)

    hook = torch.nn.modules.module.register_module_forward_hook(record)
    try:
        out16 = tr.update(batch.clone())
    finally:
        hook.remove()
    out32 = ref.update(batch.clone())
    assert dtypes == {"output": {torch.float32}, "hidden": {torch.bfloat16}}
    for key, value in out32.items():
        assert out16[key].dtype == torch.float32
        assert torch.isclose(out16[key], value, rtol=0.05, atol=0.02), (key, out16[key], value)
    assert {p.dtype for p in tr.learner.parameters()} == {torch.float32}
    for opt in tr.learner.optimizers.values():
        for state in opt.state.values():
            assert all(v.dtype == torch.float32 for v in state.values() if v.ndim > 0)


def test_float16_observations_come_back_as_float32_of_the_rounded_values():
    tr = Trainer(compose("itd3_2v2", [*TINY, "trainer.replay_obs_dtype=float16"]))
    with torch.no_grad():
        batch = tr.env.rollout(8, tr.explore, break_when_any_done=False)
    tr.buffer.extend(batch)
    assert tr.buffer.frames._storage["defenders", "observation"].dtype == torch.float16
    sample = tr.buffer.sample()
    obs = sample["defenders", "observation"]
    assert obs.dtype == torch.float32
    collected = batch["defenders", "observation"].reshape(-1, *obs.shape[1:])
    rounded = collected.half().float()
    # every sampled observation is one collected observation, rounded to float16
    for row in obs:
        assert (rounded == row).flatten(1).all(1).any()
    assert tr.update(sample)["loss_critic"].dtype == torch.float32


def test_float16_replay_stores_emfacs_cached_attention_at_half_and_returns_float32():
    """Once f_att is frozen the replay caches its top-k per frame (an observation feature):
    under float16 observations it is stored at float16 and sampled as float32."""
    tr = Trainer(compose("emfac_2v2", [*TINY, "trainer.replay_obs_dtype=float16",
                                       "algo.emfac.freeze_after=0"]))
    with torch.no_grad():
        tr.buffer.extend(tr.env.rollout(8, tr.explore, break_when_any_done=False))
    assert tr.buffer.features, "the frozen attention is cached"
    sample = tr.buffer.sample()
    for key, feature in tr.buffer.features.items():
        assert feature.values.dtype == torch.float16
        assert sample[key].dtype == torch.float32
    assert torch.isfinite(tr.update(sample)["loss_critic"])


@pytest.mark.parametrize("extra", [(), ("trainer.replay_obs_dtype=float16",),
                                   ("trainer.n_step=3", "algo.mask_done_agents=true")])
def test_the_replay_at_capacity_holds_the_bytes_predicted_before_allocation(extra):
    """bytes_at_capacity from one fake frame against the rings' real bytes once full."""
    cap = 64
    tr = Trainer(compose("emfac_3v3", [*TINY, f"trainer.buffer_size={cap}", *extra]))
    frame = tr.env.fake_tensordict().reshape(-1)[0]
    predicted = tr.buffer.bytes_at_capacity(frame)
    with torch.no_grad():
        tr.buffer.extend(tr.env.rollout(cap // 4, tr.explore, break_when_any_done=False))
    buf = tr.buffer
    assert len(buf) == cap
    stored = buf.frames._storage.bytes() + buf.transitions.storage._storage.bytes()
    assert stored == predicted


def test_a_replay_that_will_not_fit_is_refused_before_any_run_dir(monkeypatch, tmp_path,
                                                                    capsys):
    monkeypatch.setattr(emfac.trainer, "available_bytes", lambda device: 3 * 1024**3)
    code = main(["train", "itd3_30v30", "trainer.progress=false", "env.num_envs=4",
                 "trainer.frames_per_batch=32"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    line = err[0]
    assert "trainer.buffer_size=100000" in line and "free" in line
    assert "replay_obs_dtype=float16" in line
    fitting = int(line.split("trainer.buffer_size=")[-1].split()[0])
    assert 0 < fitting < 100000
    assert not (tmp_path / "runs").exists()
    # the override it names fits
    cfg = compose("itd3_30v30", ["env.num_envs=4", "trainer.frames_per_batch=32",
                                 f"trainer.buffer_size={fitting}"])
    Trainer(cfg)
