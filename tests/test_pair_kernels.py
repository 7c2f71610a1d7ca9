"""algo.emfac.pair_kernels=fused: the same scores, gradients and update as eager, in float64's
eyes, and a refused scorer that the kernels do not cover."""
import pytest
import torch
from test_trainer_common import TINY, game  # noqa: F401

from emfac.modules.attention import AgentAttention
from emfac.modules.high_level_action import Neighbourhood, mean_over_neighbours
from emfac.recipes import compose
from emfac.trainer import Trainer


def _scores_and_grads(att, obs, upstream):
    att.zero_grad(set_to_none=True)
    s = att.scores(obs)
    (s * upstream).sum().backward()
    return s.detach(), [p.grad.clone() for p in att.parameters()]


@pytest.mark.parametrize("n, batch", [(6, (32,)), (12, (4, 8))])
def test_fused_scores_and_gradients_match_a_float64_eager_reference(n, batch):
    torch.manual_seed(n)
    nb = Neighbourhood(n)
    obs_dim = 11 + 3 * (n - 1) + 3
    eager = AgentAttention(nb, obs_dim, hidden=[32])
    fused = AgentAttention(nb, obs_dim, hidden=[32], compiled=True)
    fused.load_state_dict(eager.state_dict())
    obs = torch.randn(*batch, n, obs_dim)
    upstream = torch.randn(*batch, n, n - 1)
    ref = AgentAttention(nb, obs_dim, hidden=[32]).double()
    ref.load_state_dict(eager.state_dict())
    s64, g64 = _scores_and_grads(ref, obs.double(), upstream.double())
    s32, g32 = _scores_and_grads(fused, obs, upstream)
    _, ge32 = _scores_and_grads(eager, obs, upstream)
    assert s32.dtype == torch.float32
    assert torch.allclose(s32.double(), s64, atol=1e-5)
    for fused_grad, eager_grad, exact in zip(g32, ge32, g64):
        scale = exact.abs().max()
        # no further from the exact gradient than eager float32 is, beyond float32's rounding
        err_fused = (fused_grad.double() - exact).abs().max() / scale
        err_eager = (eager_grad.double() - exact).abs().max() / scale
        assert err_fused <= max(4 * err_eager, 1e-5), (err_fused, err_eager)


def test_one_process_scores_many_shapes_without_passing_the_recompile_limit():
    """A collector, the minibatch, an evaluation and a benchmark over n call the scorer at
    many shapes in one process: more than dynamo's recompile limit (8) of them still give
    the eager scores (the kernels' sizes are symbolic, their batch dimensions flattened)."""
    torch.manual_seed(0)
    shapes = [(n, batch) for n in (3, 5, 12) for batch in ((), (1,), (7,), (2, 5))]
    assert len(shapes) > torch._dynamo.config.recompile_limit
    for n, batch in shapes:
        nb = Neighbourhood(n)
        obs_dim = 11 + 3 * (n - 1) + 3
        eager = AgentAttention(nb, obs_dim, hidden=[8])
        fused = AgentAttention(nb, obs_dim, hidden=[8], compiled=True)
        fused.load_state_dict(eager.state_dict())
        obs = torch.randn(*batch, n, obs_dim)
        with torch.no_grad():  # a collector's call
            got, want = fused.scores(obs), eager.scores(obs)
        assert got.shape == want.shape == (*batch, n, n - 1)
        assert torch.allclose(got, want, atol=1e-5), (n, batch)
        # a training call: the inputs of the kernels depend on parameters that want grads
        assert torch.allclose(fused.scores(obs).detach(), want, atol=1e-5), (n, batch)


def test_a_fused_scorer_needs_one_hidden_layer():
    with pytest.raises(ValueError, match="one hidden layer"):
        AgentAttention(Neighbourhood(4), 11 + 9 + 3, hidden=[32, 32], compiled=True)


@pytest.mark.parametrize("weighted", [False, True])
def test_the_mean_over_neighbours_by_matrix_is_the_gathered_mean(weighted):
    torch.manual_seed(0)
    values = torch.randn(16, 7, 4, dtype=torch.float64)
    mask = torch.rand(16, 7, 6) > 0.3
    weights = torch.rand(16, 7, 6, dtype=torch.float64) * mask if weighted else None
    for divide in (False, True):
        a = mean_over_neighbours(values, weights, mask, divide)
        b = mean_over_neighbours(values, weights, mask, divide, by_matrix=True)
        assert torch.allclose(a, b, atol=1e-12)


def test_a_fused_emfac_update_is_the_eager_update_to_float_rounding():
    """Same weights, same minibatch: every loss and every updated weight of the learner."""
    eager = Trainer(compose("emfac_4v4", TINY))
    fused = Trainer(compose("emfac_4v4", [*TINY, "algo.emfac.pair_kernels=fused"]))
    assert fused.learner.components.attention.compiled
    fused.learner.load_state_dict(eager.learner.state_dict())
    fused.actor.load_state_dict(eager.actor.state_dict())
    with torch.no_grad():
        eager.buffer.extend(eager.env.rollout(8, eager.explore, break_when_any_done=False))
    for _ in range(2):  # the second update takes the delayed actor step
        batch = eager.buffer.sample()
        torch.manual_seed(1)  # the same target-policy noise on both sides
        out_e = eager.update(batch.clone())
        torch.manual_seed(1)
        out_f = fused.update(batch.clone())
        assert out_e.keys() == out_f.keys()
        for key in out_e:
            assert torch.allclose(out_e[key], out_f[key], rtol=1e-4, atol=1e-6), key
    e, f = eager.learner.state_dict(), fused.learner.state_dict()
    # f_att's softmax is blind to the scorer's output bias: its gradient is rounding noise on
    # either side, which Adam scales to a whole step, so that one weight is left out
    blind = "components.attention.scorer.2.bias"
    for key, value in e.items():
        if key != blind and isinstance(value, torch.Tensor) and value.is_floating_point():
            assert torch.allclose(value, f[key], rtol=1e-4, atol=1e-6), key


def test_fused_pairs_without_a_compiler_say_so_and_run_eager(monkeypatch, capsys):
    import emfac.modules.emfac_critic_inputs as critic_inputs
    monkeypatch.setattr(critic_inputs, "compiler_available", lambda: False)
    tr = Trainer(compose("emfac_4v4", [*TINY, "algo.emfac.pair_kernels=fused"]))
    err = capsys.readouterr().err
    assert "needs a C++ compiler" in err and "running the pairs eager" in err
    assert not tr.learner.components.attention.compiled
    assert not tr.learner.components.fused_pairs


def test_under_a_flop_counter_the_fused_scores_run_eager_and_are_counted():
    """A Python dispatch mode cannot enter compiled code: the same scores, in the eager form."""
    from torch.utils.flop_counter import FlopCounterMode

    torch.manual_seed(0)
    att = AgentAttention(Neighbourhood(5), 11 + 12 + 3, hidden=[16], compiled=True)
    obs = torch.randn(8, 5, 11 + 12 + 3)
    plain = att.scores(obs)
    with FlopCounterMode(display=False) as counter:
        counted = att.scores(obs)
    assert torch.allclose(plain, counted, atol=1e-6)
    assert counter.get_total_flops() >= 2 * 8 * 5 * 4 * 3 * 16  # the pairs' first layer
