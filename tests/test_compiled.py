"""trainer.compile: the update's two losses under torch.compile compute the eager update,
in one graph each (what CUDA graphs need), and a mode or machine that cannot compile is one
line and exit 2."""
import pytest
import torch
from test_trainer_common import TINY, game  # noqa: F401

import emfac.compiled
from emfac.cli import main
from emfac.modules.pair_scores import compiler_available
from emfac.recipes import compose
from emfac.trainer import Trainer

needs_compiler = pytest.mark.skipif(not compiler_available(), reason="no C++ compiler")


def _filled(recipe, extra=()):
    tr = Trainer(compose(recipe, [*TINY, *extra]))
    with torch.no_grad():
        tr.buffer.extend(tr.env.rollout(8, tr.explore, break_when_any_done=False))
    return tr


@pytest.mark.parametrize("recipe", ["matd3_2v2", "mtmfac_2v2", "emfac_2v2"])
def test_each_loss_traces_to_one_graph_with_no_break(recipe):
    """A graph break would leave part of the update eager and outside a CUDA graph."""
    tr = _filled(recipe)
    batch = tr.buffer.sample()
    tr.learner.critic_input.prepare(batch)
    for fn in (tr.learner.loss.value_loss, tr.learner.loss.actor_loss):
        explained = torch._dynamo.explain(fn)(batch.clone())
        assert (explained.graph_count, explained.graph_break_count) == (1, 0), \
            [str(b.reason) for b in explained.break_reasons]


@needs_compiler
def test_the_compiled_update_equals_the_eager_one(monkeypatch):
    """Four updates of EMFAC (E_a and f_att training; two of them with the delayed actor step)
    on the same minibatches and random draws: every parameter ends where eager puts it, to
    within float rounding of the fused kernels, and far from where it started."""
    monkeypatch.setattr(torch._inductor.config, "fallback_random", True)  # eager's RNG draws
    eager = _filled("emfac_2v2")
    compiled = Trainer(compose("emfac_2v2", [*TINY, "trainer.compile=default"]))
    compiled.learner.load_state_dict(eager.learner.state_dict())
    start = {k: v.clone() for k, v in eager.learner.state_dict().items()
             if isinstance(v, torch.Tensor) and v.is_floating_point()}
    batches = eager.buffer.sample_many(4)
    for k, batch in enumerate(batches):
        outs = []
        for tr in (eager, compiled):
            torch.manual_seed(k)
            outs.append(tr.update(batch.clone()))
        assert outs[0].keys() == outs[1].keys()
        for key in outs[0]:
            assert torch.allclose(outs[0][key], outs[1][key], rtol=1e-4, atol=1e-6), key
    after = compiled.learner.state_dict()
    moved = 0
    for key, value in eager.learner.state_dict().items():
        if key in start:
            assert torch.allclose(value, after[key], rtol=1e-4, atol=1e-5), key
            moved += not torch.equal(value, start[key])
    assert moved > len(start) // 2


def test_an_unknown_compile_mode_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["train", "itd3_2v2", *TINY, "trainer.compile=fast"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trainer.compile must be null or one of default" in err[0]
    assert not (tmp_path / "runs").exists()


def test_no_compiler_is_one_line_that_names_the_override(monkeypatch, capsys):
    monkeypatch.setattr(emfac.compiled, "compiler_available", lambda: False)
    assert main(["train", "itd3_2v2", *TINY, "trainer.compile=default"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs a C++ compiler" in err[0]
    assert "trainer.compile=null" in err[0]
