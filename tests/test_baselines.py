"""HADDPG / HATD3 (sequential actor update, team critic), MTMFAC and EMFAC w/o EMF."""
from __future__ import annotations

import json

import pytest
import torch
from test_trainer_common import TINY, game  # noqa: F401

import emfac.learners.sequential as up
import emfac.modules.mean_field as mf
from emfac.losses import team
from emfac.modules.critic_inputs import ACTION, OBS
from emfac.modules.high_level_action import default_layout, others_index
from emfac.modules.team_critic import TeamHead
from emfac.recipes import compose
from emfac.replay import ACTING_KEY
from emfac.trainer import Trainer, resume_run, start_run

torch.set_num_threads(1)

BASELINES = ["haddpg", "hatd3", "mtmfac", "emfac_wo_emf"]
FAST = TINY + ["trainer.total_frames=256", "trainer.num_threads=1"]


# -- slice-wise Adam ----------------------------------------------------------------------
def test_slicewise_adam_is_one_adam_per_agent():
    torch.manual_seed(0)
    n = 3
    w = torch.nn.Parameter(torch.randn(n, 4, 5))
    b = torch.nn.Parameter(torch.randn(n, 1, 5))
    ref = [(torch.nn.Parameter(w[i].detach().clone()), torch.nn.Parameter(b[i].detach().clone()))
           for i in range(n)]
    ref_opt = [torch.optim.Adam(list(p), lr=0.01) for p in ref]
    opt = up.SlicewiseAdam([w, b], n, lr=0.01)
    for k in [0, 2, 0, 1, 0, 2, 2]:  # agents stepped unevenly
        gw, gb = torch.randn(n, 4, 5), torch.randn(n, 1, 5)
        w.grad, b.grad = gw.clone(), gb.clone()  # other slices' gradients must be ignored
        opt.step(agent=k)
        ref[k][0].grad, ref[k][1].grad = gw[k].clone(), gb[k].clone()
        ref_opt[k].step()
        for i in range(n):
            torch.testing.assert_close(w[i], ref[i][0], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(b[i], ref[i][1], rtol=1e-5, atol=1e-6)
    assert opt.state[w]["step"].tolist() == [3, 1, 3]
    # an Optimizer: its state_dict round-trips (the trainer's checkpoint carries it)
    opt2 = up.SlicewiseAdam([w, b], n, lr=0.01)
    opt2.load_state_dict(opt.state_dict())
    assert torch.equal(opt2.state[w]["exp_avg"], opt.state[w]["exp_avg"])


# -- the sequential update ------------------------------------------------------------------
def _trainer(recipe, extra=()):
    return Trainer(compose(recipe, TINY + ["trainer.num_threads=1", *extra]))


def _batch(trainer, size=32):
    """A replay-like minibatch from the real game (random actions as the buffer's)."""
    env = trainer.env
    td = env.rollout(8, break_when_any_done=False).reshape(-1)[:size]
    td.set(ACTION, torch.rand_like(td.get(ACTION)) * 2 - 1)
    return td


@pytest.mark.parametrize("shared", [False, True])
def test_sequential_update_sees_the_updated_actions(monkeypatch, shared):
    """Agent 2's loss is evaluated on agent 1's *updated* action: not the buffer's action, not
    the action of agent 1's actor before its step. The critic is constructed:
    Q_first = -|a_first - 0.9|^2, Q_second = -|a_second - a_first|^2. With one shared actor
    (HARL's share_param) the same holds, and the shared network takes one step per agent."""
    trainer = _trainer("hatd3_2v2", ["algo.actor_update=sequential_fixed",
                                     f"algo.share_params={str(shared).lower()}"])
    rule = trainer.learner.actor_update
    assert isinstance(rule, up.SequentialActorUpdate) and rule.fixed_order
    td = _batch(trainer)
    obs = td.get(OBS)
    with torch.no_grad():
        before = rule.actions(obs).clone()
    seen = {}

    def constructed_q(net, td_, joint, k):
        seen[k] = joint.detach().clone()
        if k == 0:
            return -((joint[..., 0, :] - 0.9) ** 2).sum(-1)
        return -((joint[..., 1, :] - joint[..., 0, :]) ** 2).sum(-1)

    monkeypatch.setattr(rule, "value_fn", lambda net, td_: lambda j, k: constructed_q(net, td_, j, k))
    params_before = [p.detach().clone() for p in trainer.learner.loss.actor_params]
    after_step, real_step = [], rule.optimizer.step

    def step(**kw):
        real_step(**kw)
        with torch.no_grad():
            after_step.append(rule.actions(obs).clone())

    monkeypatch.setattr(rule.optimizer, "step", step)
    rule(td)
    assert rule.last_order == [0, 1] and len(after_step) == 2
    # agent 0 saw everyone's current actions
    torch.testing.assert_close(seen[0], before)
    # agent 1 saw agent 0's action after agent 0's step and its own current one
    torch.testing.assert_close(seen[1][..., 0, :], after_step[0][..., 0, :])
    # (its own: the current actor's; a shared one has moved with agent 0's step)
    torch.testing.assert_close(seen[1][..., 1, :], after_step[0][..., 1, :])
    assert not torch.allclose(seen[1][..., 0, :], before[..., 0, :])  # stale: would fail
    assert not torch.allclose(seen[1][..., 0, :], td.get(ACTION)[..., 0, :])  # buffer: would fail
    st = trainer.learner.actor_opt.state[trainer.learner.loss.actor_params[0]]
    if shared:  # one network, one Adam, one step per agent
        assert isinstance(trainer.learner.actor_opt, torch.optim.Adam)
        assert all(p.shape[0] == 1 for p in trainer.learner.loss.actor_params)
        assert int(st["step"]) == 2
        return
    # both agents moved, each only on its own slice (agent 0 once, agent 1 once)
    for p0, p in zip(params_before, trainer.learner.loss.actor_params, strict=True):
        assert not torch.equal(p0[0], p[0]) and not torch.equal(p0[1], p[1])
    assert st["step"].tolist() == [1, 1]


@pytest.mark.parametrize("shared, agent_id", [(False, False), (True, False), (True, True)])
def test_agent_forward_is_the_whole_network_s_row(shared, agent_id):
    from emfac.modules.mlp import PerAgentMLP

    torch.manual_seed(0)
    mlp = PerAgentMLP(4, 6, 3, hidden=(8,), share_params=shared, agent_id=agent_id,
                      type_index=5, out_activation="tanh")
    x = torch.rand(7, 4, 6)
    full = mlp(x)
    for k in range(4):
        torch.testing.assert_close(up.agent_forward(mlp, x[:, k], k, 4), full[:, k])
    if agent_id:  # the agents differ only by their id: a forward without it would match all
        assert not torch.allclose(up.agent_forward(mlp, x[:, 0], 1, 4), full[:, 0])


@pytest.mark.parametrize("shared", [False, True])
def test_torchrl_multiagent_mlp_shares_as_the_recipe_says(shared):
    from torchrl.modules import MultiAgentMLP

    from emfac.modules.mlp import make_mlp

    torch.manual_seed(0)
    mlp = make_mlp("multiagent_mlp", 3, 6, 2, hidden=(8,), share_params=shared)
    assert isinstance(mlp, MultiAgentMLP)
    same = mlp(torch.rand(5, 1, 6).expand(5, 3, 6))  # one input for every agent
    assert torch.allclose(same[:, 0], same[:, 1]) == shared
    with pytest.raises(ValueError, match="type_input=onehot"):
        make_mlp("multiagent_mlp", 3, 6, 2, hidden=(8,), type_index=5)


@pytest.mark.parametrize("mask", [False, True])
def test_sequential_step_averages_each_agent_over_its_live_rows(monkeypatch, mask):
    """algo.mask_done_agents: agent k's Q term is the mean over the rows where agent k was
    live (the replay's ACTING_KEY), hand-computed here on a constructed critic whose value is
    a fixed number per row; without the mask, the mean over every row."""
    trainer = _trainer("hatd3_2v2", ["algo.actor_update=sequential_fixed",
                                     "algo.share_params=false", "algo.action_penalty=0",
                                     f"algo.mask_done_agents={str(mask).lower()}"])
    rule = trainer.learner.actor_update
    td = _batch(trainer)
    rows = torch.arange(td.shape[0], dtype=torch.float32)
    live = torch.rand(td.shape[0], 2, 1, generator=torch.Generator().manual_seed(3)) > 0.4
    td.set(ACTING_KEY, live)
    monkeypatch.setattr(rule, "value_fn",
                        lambda net, td_: lambda joint, k: rows + 0 * joint.sum((-2, -1)))
    monkeypatch.setattr(rule.optimizer, "step", lambda **kw: None)
    per_agent = [(rows * live[:, k, 0]).sum() / live[:, k, 0].sum() if mask else rows.mean()
                 for k in range(2)]
    assert rule(td).item() == pytest.approx(-torch.stack(per_agent).mean().item(), rel=1e-6)


def test_a_defender_done_on_every_row_is_left_where_it_is():
    """With the mask, an agent that was done on every sampled row has no Q term, so (with no
    penalty) its actor slice does not move; the other agent's does."""
    trainer = _trainer("hatd3_2v2", ["algo.share_params=false", "algo.action_penalty=0",
                                     "algo.mask_done_agents=true"])
    td = _batch(trainer)
    live = torch.ones(td.shape[0], 2, 1, dtype=torch.bool)
    live[:, 0] = False
    td.set(ACTING_KEY, live)
    before = [p.detach().clone() for p in trainer.learner.loss.actor_params]
    trainer.learner.actor_update(td)
    after = trainer.learner.loss.actor_params
    assert all(torch.equal(b[0], a[0]) for b, a in zip(before, after, strict=True))
    assert any(not torch.equal(b[1], a[1]) for b, a in zip(before, after, strict=True))


def test_agent_step_changes_only_that_agent(monkeypatch):
    trainer = _trainer("haddpg_5v5", ["algo.actor_update=sequential_fixed",
                                      "algo.share_params=false"])
    rule = trainer.learner.actor_update
    td = _batch(trainer)
    snaps = []
    real_step = rule.optimizer.step

    def step(agent=None):
        before = [p.detach().clone() for p in trainer.learner.loss.actor_params]
        real_step(agent=agent)
        snaps.append((agent, before, [p.detach().clone() for p in trainer.learner.loss.actor_params]))

    monkeypatch.setattr(rule.optimizer, "step", step)
    rule(td)
    assert [a for a, _, _ in snaps] == [0, 1, 2, 3, 4]
    for k, before, after in snaps:
        for b, a in zip(before, after, strict=True):
            others = [i for i in range(5) if i != k]
            assert torch.equal(b[others], a[others]) and not torch.equal(b[k], a[k])


def test_permutation_changes_unless_fixed():
    rule = _trainer("hatd3_5v5").learner.actor_update
    orders = {tuple(rule.order()) for _ in range(20)}
    assert len(orders) > 1 and all(sorted(o) == list(range(5)) for o in orders)
    fixed = _trainer("hatd3_5v5", ["algo.actor_update=sequential_fixed"]).learner.actor_update
    assert {tuple(fixed.order()) for _ in range(5)} == {(0, 1, 2, 3, 4)}
    # through update(): every actor update draws a fresh order
    trainer = _trainer("hatd3_5v5", ["algo.policy_delay=1"])
    td = _batch(trainer)
    seen = set()
    for _ in range(6):
        trainer.update(td)
        seen.add(tuple(trainer.learner.actor_update.last_order))
    assert len(seen) > 1


@pytest.mark.parametrize("loss,critic_input,input_norm", [
    *((loss, ci, False) for loss in ("td3", "td3_team", "ddpg", "ddpg_team")
      for ci in ("global", "global_obs")),
    ("td3_team", "global", True),  # a LayerNorm first: no split first layer, the plain path
])
def test_agent_value_is_the_critics_value(loss, critic_input, input_norm):
    """The sliced Q_k (per-agent critic) or the team value equals the full critic's output."""
    trainer = _trainer("hatd3_5v5", [f"algo.loss={loss}", f"algo.critic_input={critic_input}",
                                     f"algo.input_norm={str(input_norm).lower()}"])
    rule = trainer.learner.actor_update
    td = _batch(trainer, 16)
    net, params = rule._critic()
    with params.to_module(net, preserve_module_state=False):
        full = net(td.clone()).get(net.out_keys[-1])
        fast = rule.value_fn(net, td)  # the round's precomputed path
        for k in range(5):
            ref = full[..., k, 0] if loss in ("td3", "ddpg") else full[..., 0]
            grads = []
            for f in (lambda j, k=k: rule.agent_value(net, td, j, k),
                      lambda j, k=k: fast(j, k)):
                j = td.get(ACTION).clone().requires_grad_(True)
                q = f(j)
                torch.testing.assert_close(q, ref, rtol=1e-5, atol=1e-5)
                grads.append(torch.autograd.grad(q.sum(), j)[0])
            torch.testing.assert_close(grads[0], grads[1], rtol=1e-5, atol=1e-6)


def test_team_critic_is_one_network_on_the_team_reward():
    trainer = _trainer("hatd3_5v5", ["algo.loss=td3_team", "algo.critic_input=global"])
    head = trainer.learner.loss.module.qvalue_network[1].module
    assert isinstance(head, TeamHead)
    # one network (the twin dim 2 is TD3's), input = global state + joint action
    w0 = trainer.learner.loss.module.qvalue_network_params["module", "1", "module", "net", "0", "weight"]
    assert w0.shape == (2, 16, trainer.info["state_dim"] + 5 * 2)
    td = _batch(trainer, 16)
    team.add_team_targets(td)
    r = td.get(("next", "defenders", "reward"))
    torch.testing.assert_close(td.get(("next", team.TEAM_REWARD)), r.mean(-2))
    lc = trainer.learner.loss.value_loss(_batch(trainer, 16))
    assert torch.isfinite(lc)


def test_team_critic_takes_the_recipes_network_options():
    team_keys = ["algo.loss=td3_team", "algo.critic_input=global"]
    trainer = _trainer("hatd3_5v5", [*team_keys, "algo.input_norm=true", "algo.init=orthogonal"])
    net = trainer.learner.loss.module.qvalue_network[1].module.net
    assert isinstance(net[0], torch.nn.LayerNorm)
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    w = linears[0].weight  # orthogonal rows (out < in) with gain sqrt 2: W W^T = 2 I
    torch.testing.assert_close(w @ w.T, 2 * torch.eye(w.shape[0]), atol=1e-4, rtol=1e-4)
    assert all(torch.equal(m.bias, torch.zeros_like(m.bias)) for m in linears)
    # and the sequential update runs on it (the generic path: the first layer is the norm)
    trainer.update(_batch(trainer, 16))
    trainer.update(_batch(trainer, 16))
    plain = _trainer("hatd3_5v5", team_keys).learner.loss.module.qvalue_network[1].module.net
    assert isinstance(plain[0], torch.nn.Linear)


# -- per-type mean actions --------------------------------------------------------------------
def test_type_mean_actions_hand_computed():
    # 4 agents; type 3 has two members (0, 1), type 7 one member (2), type 5 one member (3),
    # every other type none
    types = torch.tensor([3, 3, 7, 5])
    a = torch.tensor([[0.1, 0.2], [0.3, -0.4], [0.5, 0.6], [-0.7, 0.8]])
    mean, count = mf.type_mean_actions(a, types)
    assert mean.shape == (4, 16, 2) and count.shape == (4, 16)
    # agent 2 (the only one of type 7): type 3 = mean of agents 0 and 1, type 5 = agent 3,
    # type 7 has no *other* member -> zeros and count 0
    torch.testing.assert_close(mean[2, 3], torch.tensor([0.2, -0.1]))
    torch.testing.assert_close(mean[2, 5], a[3])
    torch.testing.assert_close(mean[2, 7], torch.zeros(2))
    assert count[2].tolist() == [0, 0, 0, 2, 0, 1] + [0] * 10
    # agent 0: its own type has one other member (agent 1)
    torch.testing.assert_close(mean[0, 3], a[1])
    torch.testing.assert_close(mean[0, 7], a[2])
    assert count[0, 3] == 1 and count[0, 0] == 0
    # a type of none (e.g. 0, 12): zeros for everyone
    assert mean[:, [0, 12]].abs().sum() == 0 and count[:, [0, 12]].sum() == 0
    # neighbour mask: agent 1 done (not a neighbour of anybody) -> agent 0's type 3 is empty
    mask = torch.ones(4, 3, dtype=torch.bool)
    mask[0, 0] = mask[2, 1] = mask[3, 1] = False  # agent 1 is block 0 of agent 0, 1 of 2 and 3
    mean, count = mf.type_mean_actions(a, types, mask)
    torch.testing.assert_close(mean[0, 3], torch.zeros(2))
    assert count[0, 3] == 0
    torch.testing.assert_close(mean[2, 3], a[0])
    # attention weights: agent 2 weights agent 0 by 0.25, agent 1 by 0.75, agent 3 by 0
    w = torch.zeros(4, 3)
    w[2] = torch.tensor([0.25, 0.75, 0.0])
    mean, mass = mf.type_mean_actions(a, types, None, weights=w)
    torch.testing.assert_close(mean[2, 3], 0.25 * a[0] + 0.75 * a[1])
    torch.testing.assert_close(mass[2, 3], torch.tensor(1.0))
    torch.testing.assert_close(mean[2, 5], torch.zeros(2))  # kept with weight 0: absent
    assert mass[2, 5] == 0


def _obs(types, far=()):
    """An observation of the default layout with the given types; agents in ``far`` done."""
    n = len(types)
    lay = default_layout(n)
    obs = torch.rand(n, lay["target"].stop) * 0.5 + 0.1  # distances < far distance 5
    obs[:, 8] = torch.tensor(types, dtype=torch.float32) / 15
    idx = others_index(n)
    for i in range(n):
        for kb in range(n - 1):
            if int(idx[i, kb]) in far:
                obs[i, 9 + 3 * kb] = 5.0
    return obs


def test_mtmf_builder_reads_types_from_the_observation():
    types = [3, 3, 7, 5]
    a = torch.tensor([[0.1, 0.2], [0.3, -0.4], [0.5, 0.6], [-0.7, 0.8]])
    obs = _obs(types, far={3})
    b = mf.MultiTypeMeanFieldInput(4, obs.shape[-1], 2)
    assert b.out_dim == obs.shape[-1] + 2 + 16 * 3
    from tensordict import TensorDict

    x = b(TensorDict({OBS: obs[None], ACTION: a[None]}, batch_size=[1]))["defenders",
                                                                         "critic_input"][0]
    o = obs.shape[-1]
    torch.testing.assert_close(x[:, :o], obs)
    torch.testing.assert_close(x[:, o:o + 2], a)
    blocks = x[:, o + 2:].reshape(4, 16, 3)
    torch.testing.assert_close(blocks[2, 3], torch.tensor([0.2, -0.1, 1.0]))
    torch.testing.assert_close(blocks[2, 5], torch.zeros(3))  # its only member is done
    torch.testing.assert_close(blocks[0, 7], torch.tensor([0.5, 0.6, 1.0]))
    torch.testing.assert_close(blocks[2, 7], torch.zeros(3))  # no other member of type 7


def test_mtmf_attention_builder_weights_obs_and_type_means():
    trainer = _trainer("emfac_wo_emf_5v5")
    b = trainer.learner.critic_input
    assert isinstance(b, mf.AttentionMultiTypeMeanFieldInput)
    comps = trainer.learner.components
    td = _batch(trainer, 8)
    obs, a = td.get(OBS), td.get(ACTION)
    x = b(td.clone()).get(("defenders", "critic_input"))
    o = obs.shape[-1]
    w = comps.topk_weights(obs)
    torch.testing.assert_close(x[..., :o], comps.neighbourhood.weight_observation(obs, w))
    blocks = x[..., o + 2:].unflatten(-1, (16, 3))
    # the masses are the kept attention weights per type: they sum to 1 (one kept at 5v5)
    live = comps.neighbourhood.mask(obs).any(-1)
    torch.testing.assert_close(blocks[..., 2].sum(-1)[live], torch.ones(int(live.sum())))
    # the weighted per-type means, summed with their masses, give the weighted mean action
    from emfac.modules.high_level_action import mean_over_neighbours

    ref = mean_over_neighbours(a, w, comps.neighbourhood.mask(obs))
    torch.testing.assert_close((blocks[..., :2] * blocks[..., 2:]).sum(-2), ref)


@pytest.mark.parametrize("n", [2, 5, 10, 20, 30, 50])
@pytest.mark.parametrize("algo", BASELINES)
def test_recipe_resolves_at_every_scale(algo, n):
    from emfac.recipes import list_recipes

    cfg = compose(f"{algo}_{n}v{n}")
    assert cfg.algo.name == algo and cfg.env.n_defenders == n
    assert f"{algo}_{n}v{n}" in list_recipes()
    # identical hyperparameters for every algorithm (the paper's comparison)
    ref = compose(f"itd3_{n}v{n}")
    for key in ("hidden", "exploration_noise", "policy_noise", "noise_clip", "type_input"):
        assert cfg.algo[key] == ref.algo[key], key
    assert cfg.trainer == ref.trainer
    if algo in ("haddpg", "hatd3"):  # one shared actor, per-agent critics (docs/learning.md)
        assert (cfg.algo.actor_update, cfg.algo.critic_input, cfg.algo.loss) == (
            "sequential", "agent_global", "td3" if algo == "hatd3" else "ddpg")
        assert cfg.algo.share_params and cfg.algo.policy_delay == (2 if algo == "hatd3" else 1)


# -- every recipe end to end ------------------------------------------------------------------
@pytest.mark.parametrize("n", [2, 5])
@pytest.mark.parametrize("algo", BASELINES)
def test_baseline_recipe_end_to_end(algo, n):
    trainer = start_run(compose(f"{algo}_{n}v{n}", FAST))
    if algo == "emfac_wo_emf":
        enc = {k: v.clone() for k, v in trainer.learner.components.encoder.state_dict().items()}
        # at 2v2 the one neighbour always has weight 1: f_att gets no gradient, D_R does
        part = "attention" if n > 2 else "reward_decoder"
        att = {k: v.clone() for k, v in getattr(trainer.learner.components, part).state_dict().items()}
    summary = trainer.train()
    on_disk = json.loads((trainer.run_dir / "summary.json").read_text())
    assert on_disk["frames"] == 256 and on_disk["updates"] > 0 and summary["frames"] == 256
    assert 0 <= on_disk["success_rate"] <= 1 and 0 <= on_disk["collision_rate"] <= 1
    assert (trainer.run_dir / "checkpoints" / "last.pt").exists()
    if algo in ("haddpg", "hatd3"):
        steps = trainer.learner.actor_opt.state[trainer.learner.loss.actor_params[0]]["step"]
        actor_updates = trainer.updates // trainer.learner.loss.policy_delay
        if trainer.learner.actor_update.shared:  # one network: a step per agent per actor update
            assert int(steps) == actor_updates * n
        else:
            assert isinstance(trainer.learner.actor_opt, up.SlicewiseAdam)
            assert steps.tolist() == [actor_updates] * n  # every agent once per actor update
    if algo == "emfac_wo_emf":
        comps = trainer.learner.components
        aux = trainer.learner.representation
        assert aux.train_attention and not aux.train_encoder and aux.steps == trainer.updates
        assert all(torch.equal(enc[k], v) for k, v in comps.encoder.state_dict().items())
        assert any(not torch.equal(att[k], v)
                   for k, v in getattr(comps, part).state_dict().items())


def test_hatd3_resume_restores_the_per_agent_adam():
    trainer = start_run(compose("hatd3_2v2", FAST + ["run.id=r", "algo.share_params=false"]))
    trainer.train()
    p0 = trainer.learner.loss.actor_params[0]
    ref = {k: v.clone() for k, v in trainer.learner.actor_opt.state[p0].items()}
    again = resume_run(trainer.run_dir)
    again.load_checkpoint()
    assert isinstance(again.learner.actor_opt, up.SlicewiseAdam)
    st = again.learner.actor_opt.state[again.learner.loss.actor_params[0]]
    for k, v in ref.items():
        assert torch.equal(st[k], v)

