"""trainer.agent_rows: the TD3 losses over drawn (frame, agent) rows of a minibatch.

Each check compares the drawn-rows loss with the every-row loss of the same weights and
minibatch, restricted by hand to the drawn rows: the same TD targets, the same loss and the
same critic gradients, so the heads' row selection changes nothing but which rows count.
"""
import pytest
import torch
from test_trainer_common import TINY, game  # noqa: F401

from emfac.cli import main
from emfac.errors import RecipeError
from emfac.losses.td3 import take_rows
from emfac.recipes import compose
from emfac.replay import ACTING_KEY
from emfac.trainer import Trainer

N = 3
FRAMES = 16  # TINY's batch_size


def _filled(recipe, extra=()):
    tr = Trainer(compose(recipe, [*TINY, *extra]))
    with torch.no_grad():
        tr.buffer.extend(tr.env.rollout(16, tr.explore, break_when_any_done=False))
    return tr


def _masked_mean(x, mask):
    if mask is None:
        return x.mean()
    return (x * mask).sum() / mask.sum().clamp_min(1)


@pytest.mark.parametrize("vmap", [False, True])
@pytest.mark.parametrize("mask", [False, True])
@pytest.mark.parametrize("recipe", ["itd3_3v3", "emfac_3v3", "mtmfac_3v3"])
def test_the_drawn_rows_loss_is_the_every_row_loss_restricted_to_those_rows(recipe, mask,
                                                                           vmap):
    per_agent = 5
    tr = _filled(recipe, [f"trainer.agent_rows={per_agent * N}",
                          f"algo.mask_done_agents={str(mask).lower()}",
                          f"algo.vmap_critics={str(vmap).lower()}"])
    m = tr.learner.loss.module
    assert m.agent_rows == per_agent * N
    td = tr.buffer.sample()
    tr.learner.critic_input.prepare(td)
    params = list(m.qvalue_network_params.values(True, True))

    torch.manual_seed(3)
    loss, meta = m.value_loss(td)
    grads = torch.autograd.grad(loss, params)
    torch.manual_seed(3)
    rows = m.draw_rows(td)  # the same draw, and the smoothing noise after it
    assert rows.shape == (per_agent, N)
    for j in range(N):  # distinct frames per agent
        assert len(set(rows[:, j].tolist())) == per_agent
    m.agent_rows = None
    _, every = m.value_loss(td)
    acting = td.get(ACTING_KEY).squeeze(-1).float() if mask else None
    drawn = every["td_error"].sum(0)[rows, torch.arange(N)]  # by hand: agent j at its frames
    ref = _masked_mean(drawn, None if acting is None else take_rows(acting, rows))
    torch.testing.assert_close(loss, ref)
    torch.testing.assert_close(meta["target_value"], take_rows(every["target_value"], rows))
    for g, r in zip(grads, torch.autograd.grad(ref, params), strict=True):
        torch.testing.assert_close(g, r)

    m.agent_rows = per_agent * N
    torch.manual_seed(4)
    actor_loss, actor_meta = m.actor_loss(td)
    torch.manual_seed(4)
    rows = m.draw_rows(td)
    m.agent_rows = None
    _, every = m.actor_loss(td)
    q = take_rows(every["state_action_value_actor"], rows)
    torch.testing.assert_close(actor_meta["state_action_value_actor"], q)
    torch.testing.assert_close(
        actor_loss, _masked_mean(-q, None if acting is None else take_rows(acting, rows)))


def test_every_row_drawn_is_the_every_row_loss():
    tr = _filled("itd3_3v3", [f"trainer.agent_rows={FRAMES * N}"])
    m = tr.learner.loss.module
    td = tr.buffer.sample()
    torch.manual_seed(0)
    m.draw_rows(td)
    state = torch.get_rng_state()
    torch.manual_seed(0)
    drawn, _ = m.value_loss(td)
    m.agent_rows = None
    torch.set_rng_state(state)  # the smoothing noise the drawn loss had
    every, _ = m.value_loss(td)
    torch.testing.assert_close(drawn, every)


@pytest.mark.parametrize("recipe", ["itd3_3v3", "emfac_3v3"])
def test_a_run_with_agent_rows_trains(recipe):
    tr = _filled(recipe, [f"trainer.agent_rows={4 * N}"])
    before = [p.detach().clone() for p in tr.learner.loss.critic_params]
    for _ in range(2):
        out = tr.learner.update(tr.buffer.sample())
    assert all(torch.isfinite(v).all() for v in out.values())
    assert any(not torch.equal(a, b) for a, b in zip(before, tr.learner.loss.critic_params))


@pytest.mark.parametrize("rows, says", [
    (7, "must be null or a multiple of env.n_defenders (3)"),
    (FRAMES * N + N, f"to the {FRAMES * N} (frame, agent) rows a minibatch holds"),
    (0, "must be null or a multiple"),
])
def test_an_impossible_agent_rows_is_one_line_and_exit_2(rows, says, tmp_path, capsys):
    assert main(["train", "itd3_3v3", *TINY, f"trainer.agent_rows={rows}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("recipe, extra", [("hatd3_3v3", []), ("iddpg_3v3", []),
                                           ("itd3_3v3", ["algo.loss=td3_stock"])])
def test_a_learner_whose_update_reads_every_row_refuses_agent_rows(recipe, extra):
    with pytest.raises(RecipeError, match="trainer.agent_rows=6 is not taken"):
        Trainer(compose(recipe, [*TINY, "trainer.agent_rows=6", *extra]))


def _with_dropped_rows(td, seed=0):
    """``td`` whose done-agent mask drops about 40 % of each agent's rows, none of them all."""
    g = torch.Generator().manual_seed(seed)
    keep = torch.rand(td.batch_size[0], N, 1, generator=g) > 0.4
    keep[0] = True  # every agent keeps a row
    keep[-1] = False  # and drops one: the live rows are fewer than the frames
    td.set(ACTING_KEY, keep)
    return td


@pytest.mark.parametrize("recipe", ["itd3_3v3", "emfac_3v3", "mtmfac_3v3", "matd3_3v3"])
def test_the_live_rows_loss_is_the_masked_every_row_loss(recipe):
    """The heads on the rows the mask keeps give the masked every-row losses, TD targets and
    critic gradients of the same weights and minibatch."""
    tr = _filled(recipe, ["algo.mask_done_agents=true", "trainer.live_rows=true"])
    m = tr.learner.loss.module
    td = _with_dropped_rows(tr.buffer.sample())
    tr.learner.critic_input.prepare(td)
    rows = m.live_rows_of(td)
    keep = td.get(ACTING_KEY).squeeze(-1)
    assert rows.shape == (int(keep.sum(0).max()), N) and rows.shape[0] < FRAMES
    for j in range(N):  # every kept frame of agent j, then padding it drops
        kept = keep[:, j].nonzero().squeeze(-1)
        assert torch.equal(rows[:len(kept), j], kept)
        assert not keep[rows[len(kept):, j], j].any()
    params = list(m.qvalue_network_params.values(True, True))
    out = {}
    for live in (True, False):
        m.live_rows = live
        torch.manual_seed(3)
        loss, meta = m.value_loss(td)
        torch.manual_seed(4)
        actor, _ = m.actor_loss(td)
        out[live] = (loss, torch.autograd.grad(loss, params), actor, meta["target_value"])
    (loss, grads, actor, target), (ref, ref_grads, ref_actor, ref_target) = out[True], out[False]
    torch.testing.assert_close(loss, ref)
    torch.testing.assert_close(actor, ref_actor)
    torch.testing.assert_close(target, take_rows(ref_target, rows))
    for g, r in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(g, r)


@pytest.mark.parametrize("extra, says", [
    (["trainer.live_rows=true"], "algo.mask_done_agents=false keeps every row"),
    (["trainer.live_rows=true", "algo.mask_done_agents=true", "trainer.agent_rows=6"],
     "both choose the rows"),
])
def test_live_rows_without_a_mask_or_with_agent_rows_is_one_line_and_exit_2(
        extra, says, tmp_path, capsys):
    assert main(["train", "itd3_3v3", *TINY, *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not (tmp_path / "runs").exists()


def test_a_learner_whose_update_reads_every_row_refuses_live_rows():
    with pytest.raises(RecipeError, match="trainer.live_rows=True is not taken"):
        Trainer(compose("hatd3_3v3", [*TINY, "trainer.live_rows=true",
                                      "algo.mask_done_agents=true"]))
