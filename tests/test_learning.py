"""The learners' gradients and the learning levers (docs/learning.md)."""
from __future__ import annotations

import pytest
import torch
from test_trainer_common import TINY, game  # noqa: F401

from emfac.modules.critic_inputs import ACTION
from emfac.recipes import compose
from emfac.trainer import Trainer

torch.set_num_threads(1)


def _trainer(recipe, extra=()):
    return Trainer(compose(recipe, TINY + ["trainer.num_threads=1", *extra]))


def _batch(trainer, size=32):
    td = trainer.env.rollout(8, break_when_any_done=False).reshape(-1)[:size]
    td.set(ACTION, torch.rand_like(td.get(ACTION)) * 2 - 1)
    return td


def _actor_grads(trainer, td):
    """Per-agent gradient of the actor loss: one flat vector per agent, ``(n, P)``."""
    params = trainer.learner.loss.actor_params
    for p in params:
        p.grad = None
    trainer.learner.loss.actor_loss(td).backward()
    return torch.cat([p.grad.reshape(p.shape[0], -1) for p in params], -1)


def _critic_slices(trainer):
    """The first twin critic's stacked weights (agent on the dim after the twin dim)."""
    return [p for p in trainer.learner.loss.module.qvalue_network_params.values(True, True)]


@pytest.mark.parametrize("critic_input", ["global", "agent_global"])
@pytest.mark.parametrize("recipe", ["matd3_3v3", "maddpg_3v3"])
def test_maddpg_actor_follows_its_own_critic_only(recipe, critic_input):
    """MADDPG: actor i climbs dQ_i/da_i. Perturbing the other agents' critics leaves actor i's
    gradient unchanged; perturbing its own critic changes it."""
    torch.manual_seed(0)
    # one critic per agent, to perturb
    trainer = _trainer(recipe, ["algo.share_params=false", f"algo.critic_input={critic_input}"])
    td = _batch(trainer)
    g0 = _actor_grads(trainer, td)
    module = trainer.learner.loss.module
    params = (module.qvalue_network_params if hasattr(module, "qvalue_network_params")
              else module.value_network_params)
    agent_dim = 1 if hasattr(module, "qvalue_network_params") else 0  # twin dim first (TD3)
    with torch.no_grad():
        for p in params.values(True, True):
            idx = [slice(None)] * p.dim()
            idx[agent_dim] = slice(1, None)  # every critic but agent 0's
            p.data[tuple(idx)] += torch.randn_like(p.data[tuple(idx)])
    g1 = _actor_grads(trainer, td)
    torch.testing.assert_close(g1[0], g0[0])
    assert not torch.allclose(g1[1], g0[1])
    with torch.no_grad():
        for p in params.values(True, True):
            idx = [slice(None)] * p.dim()
            idx[agent_dim] = 0
            p.data[tuple(idx)] += torch.randn_like(p.data[tuple(idx)])
    g2 = _actor_grads(trainer, td)
    assert not torch.allclose(g2[0], g1[0])


def test_maddpg_critic_values_unchanged_by_the_gradient_masking():
    """The actor step's critic input has the same values as the plain joint action."""
    torch.manual_seed(0)
    trainer = _trainer("matd3_3v3")
    td = _batch(trainer)
    builder = trainer.learner.critic_input
    plain = builder.build(td)
    a = td.get(ACTION).clone().requires_grad_(True)
    masked = builder.build(td.clone().set(ACTION, a))
    torch.testing.assert_close(masked, plain)


def test_agent_global_input_is_own_obs_own_action_state_then_the_others():
    """Row i of ``agent_global`` is [o_i, a_i, s, a_j for j != i in index order], built here
    by a plain loop; a shared critic over it gets the type one-hot and no agent id."""
    torch.manual_seed(0)
    trainer = _trainer("matd3_3v3", ["algo.critic_input=agent_global"])
    td = _batch(trainer)
    obs, state, act = td.get(("defenders", "observation")), td.get("state"), td.get(ACTION)
    want = torch.stack([
        torch.cat([obs[:, i], act[:, i], state, *[act[:, j] for j in range(3) if j != i]], -1)
        for i in range(3)], 1)
    builder = trainer.learner.critic_input
    torch.testing.assert_close(builder.build(td), want)
    assert builder.out_dim == want.shape[-1]
    net = trainer.learner.loss_module.qvalue_network[1].module
    assert net.share_params and not net.agent_id


@pytest.mark.parametrize("recipe", ["matd3_3v3", "hatd3_3v3"])
def test_global_obs_input_is_the_state_every_observation_and_the_joint_action(recipe):
    """``global_obs``: [s, o_1..o_n, a_1..a_n], the same row for every agent (a team critic
    takes it)."""
    torch.manual_seed(0)
    trainer = _trainer(recipe, ["algo.critic_input=global_obs"])
    td = _batch(trainer)
    obs, state, act = td.get(("defenders", "observation")), td.get("state"), td.get(ACTION)
    row = torch.cat([state, obs.flatten(-2), act.flatten(-2)], -1)
    builder = trainer.learner.critic_input
    torch.testing.assert_close(builder.build(td), row.unsqueeze(1).expand(-1, 3, -1))
    assert builder.out_dim == row.shape[-1]
    trainer.update(td)  # the loss (per-agent or team critic) runs on it


def test_type_onehot_reads_the_observation_type():
    from emfac.modules.mlp import TypeOneHot

    types = torch.tensor([0, 3, 15, 8])
    x = torch.zeros(4, 10)
    x[:, 8] = types / 15
    out = TypeOneHot(8)(x)
    assert out.shape == (4, 26)
    torch.testing.assert_close(out[:, :10], x)
    torch.testing.assert_close(out[:, 10:], torch.nn.functional.one_hot(types, 16).float())


@pytest.mark.parametrize("recipe", ["itd3_3v3", "matd3_3v3", "emfac_3v3", "mtmfac_3v3"])
def test_shared_params_one_network_for_every_agent(recipe):
    """share_params: exchangeable agents; two agents with the same observation act alike (a
    shared actor), and the actor holds one weight stack."""
    torch.manual_seed(0)
    trainer = _trainer(recipe, ["algo.share_params=true", "algo.type_input=onehot",
                                "algo.input_norm=true", "algo.init=orthogonal"])
    net = trainer.actor.module
    assert all(p.shape[0] == 1 for p in net.parameters())
    td = _batch(trainer)
    obs = td.get(("defenders", "observation")).clone()
    obs[..., 1, :] = obs[..., 0, :]
    act = trainer.actor(td.clone().set(("defenders", "observation"), obs)).get(ACTION)
    torch.testing.assert_close(act[..., 1, :], act[..., 0, :])
    out = trainer.update(td)  # one full update runs with every option on
    assert torch.isfinite(out["loss_critic"])


def test_orthogonal_init_starts_near_the_zero_action():
    torch.manual_seed(0)
    trainer = _trainer("itd3_3v3", ["algo.init=orthogonal"])
    act = trainer.actor(_batch(trainer)).get(ACTION)
    assert act.abs().max() < 0.1
    default = _trainer("itd3_3v3").actor(_batch(trainer)).get(ACTION)
    assert default.abs().max() > 0.1


@pytest.mark.parametrize("recipe", ["itd3_2v2", "maddpg_2v2"])
def test_action_penalty_adds_the_mean_squared_action(recipe):
    torch.manual_seed(0)
    plain = _trainer(recipe, ["algo.action_penalty=0.0"])
    penal = _trainer(recipe, ["algo.action_penalty=0.5"])
    penal.learner.loss.module.load_state_dict(plain.learner.loss.module.state_dict())
    td = _batch(plain)
    a = plain.actor(td.clone()).get(ACTION)
    expected = plain.learner.loss.actor_loss(td.clone()) + 0.5 * a.pow(2).mean()
    torch.testing.assert_close(penal.learner.loss.actor_loss(td.clone()), expected)


def test_the_asymmetric_critic_reads_the_state_and_trains_an_independent_learner(tmp_path):
    """``local_state``: row i is [o_i, a_i, s]; the actor's input is unchanged, and ITD3
    trains through it (the replay keeps ``"state"``)."""
    torch.manual_seed(0)
    trainer = _trainer("itd3_3v3", ["algo.critic_input=local_state"])
    td = _batch(trainer)
    obs, state, act = td.get(("defenders", "observation")), td.get("state"), td.get(ACTION)
    want = torch.stack([torch.cat([obs[:, i], act[:, i], state], -1) for i in range(3)], 1)
    builder = trainer.learner.critic_input
    torch.testing.assert_close(builder.build(td), want)
    assert builder.out_dim == want.shape[-1]
    assert "state" not in trainer.actor.in_keys
    from emfac.trainer import start_run

    run = start_run(compose("itd3_3v3", TINY + ["trainer.num_threads=1", f"run.root={tmp_path}",
                                               "algo.critic_input=local_state"]))
    assert run.train()["updates"] > 0
