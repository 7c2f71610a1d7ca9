"""EMFAC modules: E_a/D_s, f_att/D_R, top-k, freezing, gradient isolation, critic inputs."""
from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

import emfac.losses
import emfac.modules  # noqa: F401
from emfac.losses.representation import RepresentationLoss
from emfac.modules.attention import (
    AttentionWeightedObservation,
    NoGrad,
    TopKAttention,
    masked_softmax,
    topk_softmax,
)
from emfac.modules.emfac_critic_inputs import VARIANTS, EMFACComponents, emfac_config
from emfac.modules.high_level_action import (
    HighLevelActionEncoder,
    MeanHighLevelAction,
    Neighbourhood,
    default_layout,
    gather_others,
    mean_over_neighbours,
    n_kept,
    types_from_obs,
)
from emfac.registry import CRITIC_INPUTS

OBS, ACTION = ("defenders", "observation"), ("defenders", "action")
ROOT = Path(__file__).resolve().parent.parent
SMALL = {"encoder_hidden": [32, 32], "decoder_hidden": [32, 32], "attention_hidden": [32]}


@pytest.fixture(autouse=True)
def one_thread():
    """Small tensors on a shared machine: extra threads only contend (10-20x slower here)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def synthetic_obs(B, n, gen, d_lo=0.2, d_hi=3.0):
    """Observations in the environment's layout with random self, others and target parts."""
    L = default_layout(n)
    obs = torch.randn(B, n, L["target"].stop, generator=gen) * 0.5
    types = torch.randint(0, 16, (B, n), generator=gen)
    obs[..., 8] = types / 15
    if n > 1:
        tri = obs[..., L["others"]].unflatten(-1, (n - 1, 3))
        tri[..., 0] = d_lo + (d_hi - d_lo) * torch.rand(B, n, n - 1, generator=gen)
        tri[..., 1:] = torch.rand(B, n, n - 1, 2, generator=gen) * 2 - 1
        obs[..., L["others"]] = tri.flatten(-2)
    return obs, types


def components(n, **kw):
    L = default_layout(n)
    return EMFACComponents(n, L["target"].stop, 2, L, **{**SMALL, **kw})


# -- helpers ------------------------------------------------------------------------------------
def test_gather_others_matches_the_environment_order():
    n = 5
    x = torch.arange(n).float().unsqueeze(-1)  # agent id
    got = gather_others(x, n).squeeze(-1)
    for i in range(n):
        assert got[i].tolist() == [j for j in range(n) if j != i]


def test_types_read_back_from_the_real_observation():
    from perimeter_defense import PerimeterDefenseEnv

    env = PerimeterDefenseEnv(5, batch_size=(8,), seed=3)
    td = env.reset()
    assert torch.equal(types_from_obs(td[OBS], env.obs_layout), td["defenders", "dynamics_type"])


def test_mean_over_neighbours_vectorised_equals_loop_and_skips_done_agents():
    g = torch.Generator().manual_seed(0)
    n, B, h = 5, 7, 4
    obs, _ = synthetic_obs(B, n, g)
    L = default_layout(n)
    obs[:, 0, L["others"].start] = 5.0  # agent 0 sees other block 0 (agent 1) as done
    nb = Neighbourhood(n, L)
    mask = nb.mask(obs)
    v = torch.randn(B, n, h, generator=g)
    w = torch.rand(B, n, n - 1, generator=g)
    plain, weighted = mean_over_neighbours(v, None, mask), mean_over_neighbours(v, w, mask)
    for b in range(B):
        for i in range(n):
            others = [j for j in range(n) if j != i]
            keep = [(k, j) for k, j in enumerate(others) if mask[b, i, k]]
            ref = sum(v[b, j] for _, j in keep) / len(keep)
            torch.testing.assert_close(plain[b, i], ref)
            torch.testing.assert_close(weighted[b, i], sum(w[b, i, k] * v[b, j]
                                                           for k, j in enumerate(others)))
    assert not mask[:, 0, 0].any() and mask[:, 1:].all()
    # n = 1: no neighbour, zero mean
    assert torch.equal(mean_over_neighbours(torch.ones(3, 1, h)), torch.zeros(3, 1, h))


def test_radius_neighbourhood():
    g = torch.Generator().manual_seed(1)
    obs, _ = synthetic_obs(16, 4, g)
    nb = Neighbourhood(4, default_layout(4), radius=1.0)
    assert torch.equal(nb.mask(obs), nb.blocks(obs)[..., 0] <= 1.0)


# -- top-k --------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 5, 11, 31])
@pytest.mark.parametrize("k", [0.0, 0.1, 0.3, 0.5, 1.0])
def test_topk_keeps_floor_k_others_and_sums_to_one(n, k):
    g = torch.Generator().manual_seed(n)
    scores = torch.randn(64, n, n - 1, generator=g)
    w = topk_softmax(scores, k)
    assert w.shape == (64, n, n - 1)
    K = n_kept(k, n - 1)
    expect = 0 if (k == 0 or n == 1) else min(max(int(k * (n - 1) + 1e-9), 1), n - 1)
    assert K == expect
    assert ((w > 0).sum(-1) == K).all()
    sums = w.sum(-1)
    torch.testing.assert_close(sums, torch.full_like(sums, 1.0 if K else 0.0))
    if K:
        # the kept ones are the top-K scores, and softmax over them
        top = scores.topk(K, -1)
        torch.testing.assert_close(w.gather(-1, top.indices), torch.softmax(top.values, -1))
    if k == 1.0 and n > 1:
        torch.testing.assert_close(w, torch.softmax(scores, -1))  # dense attention


def test_topk_counts_and_k0_k1():
    assert [n_kept(0.3, n - 1) for n in (2, 3, 5, 10, 11, 21, 50)] == [1, 1, 1, 2, 3, 6, 14]
    assert n_kept(0.3, 9, min_keep=0) == 2 and n_kept(0.3, 1, min_keep=0) == 0
    assert n_kept(0.0, 9) == 0 and n_kept(1.0, 9) == 9


def test_topk_never_keeps_a_done_agent():
    scores = torch.tensor([[[5.0, 1.0, 0.0, -1.0]]])
    mask = torch.tensor([[[False, True, True, True]]])
    w = topk_softmax(scores, 0.5, mask)  # K = 2 of 4: agents 1 and 2
    assert w[0, 0, 0] == 0 and (w[0, 0, 1:3] > 0).all() and w[0, 0, 3] == 0
    # fewer neighbours than K: all of them
    w = topk_softmax(scores, 1.0, torch.tensor([[[False, False, True, False]]]))
    assert w.tolist() == [[[0.0, 0.0, 1.0, 0.0]]]
    # no neighbour at all: all zero
    assert masked_softmax(scores, torch.zeros_like(mask)).abs().sum() == 0


def test_attention_modules_work_for_one_agent():
    n = 1
    c = components(n)
    obs, _ = synthetic_obs(3, n, torch.Generator().manual_seed(0))
    td = TensorDict({OBS: obs}, [3, n])
    td = TopKAttention(0.3)(c.attention(td))
    assert td["defenders", "attention_weights"].shape == (3, 1, 0)
    td = AttentionWeightedObservation(c.neighbourhood)(td)
    assert torch.equal(td["defenders", "attended_observation"], obs)
    for name in VARIANTS:
        x = c.critic_input(obs, torch.zeros(3, 1, 2), *VARIANTS[name])
        assert x.shape == (3, 1, obs.shape[-1] + 2 + 4)  # [s, a_i, ma]


# -- learning -----------------------------------------------------------------------------------
def test_encoder_and_state_decoder_learn_neighbour_dependent_dynamics():
    """s' = s + mean_j g(type_j, a_j) on a part of s: only the neighbours' actions explain it."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    B, n = 512, 4
    obs, types = synthetic_obs(B, n, g)
    action = torch.rand(B, n, 2, generator=g) * 2 - 1
    gain = torch.where(types < 8, 1.0, -1.0) * (1 + (types % 4) / 3)  # heterogeneous types
    effect = torch.stack([gain * action[..., 0], gain * action[..., 1] ** 2], -1)
    nxt = obs.clone()
    nxt[..., 0:2] += 0.5 * mean_over_neighbours(effect)
    td = TensorDict({OBS: obs, ACTION: action, ("next", *OBS): nxt}, [B])
    c = components(n)
    rep = RepresentationLoss(c, lr=3e-3, freeze_after=None, train_attention=False)
    with torch.no_grad():
        first = rep.losses(td)["loss_state_decoder"].item()
    for _ in range(300):
        out = rep(td)
    last = out["loss_state_decoder"].item()
    assert last < 0.15 * first, (first, last)
    # and far below the best prediction that ignores the neighbours' actions (s' = s)
    blind = torch.nn.functional.huber_loss(obs, nxt).item()
    assert last < 0.1 * blind, (blind, last)


def test_attention_learns_the_two_nearest_others():
    """r_i depends only on the two nearest other agents: f_att must rank them first."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    B, n = 512, 6
    obs, _ = synthetic_obs(B, n, g)
    nb = Neighbourhood(n, default_layout(n))
    tri = nb.blocks(obs)
    nearest = tri[..., 0].topk(2, -1, largest=False).indices  # (B, n, 2)
    yaw = tri[..., 2].gather(-1, nearest)
    reward = yaw.sum(-1, keepdim=True)
    action = torch.rand(B, n, 2, generator=g) * 2 - 1
    td = TensorDict({OBS: obs, ACTION: action, ("next", "defenders", "reward"): reward}, [B])
    c = components(n)
    rep = RepresentationLoss(c, lr=3e-3, freeze_after=None, train_encoder=False)
    for _ in range(400):
        rep(td)
    with torch.no_grad():
        top2 = c.attention.scores(obs).topk(2, -1).indices
    same = (top2.sort(-1).values == nearest.sort(-1).values).all(-1).float().mean().item()
    assert same > 0.7, same


# -- freezing and gradient isolation ------------------------------------------------------------
def snapshot(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def batch(n, B=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs, _ = synthetic_obs(B, n, g)
    nxt, _ = synthetic_obs(B, n, g)
    nxt[..., 8] = obs[..., 8]
    return TensorDict({
        OBS: obs, ACTION: torch.rand(B, n, 2, generator=g) * 2 - 1,
        ("next", *OBS): nxt, ("next", "defenders", "reward"): torch.randn(B, n, 1, generator=g),
    }, [B])


def test_frozen_modules_get_no_gradient_and_do_not_change():
    c = components(5)
    rep = RepresentationLoss(c, lr=1e-2, freeze_after=3)
    before = snapshot(c)
    outs = [rep(batch(5, seed=s)) for s in range(3)]
    assert all("loss_state_decoder" in o and "loss_reward_decoder" in o for o in outs)
    assert rep.frozen and rep.steps == 3
    assert any(not torch.equal(before[k], v) for k, v in c.state_dict().items())
    frozen = snapshot(c)
    for s in range(5):
        assert rep(batch(5, seed=10 + s)) == {}
    assert all(not p.requires_grad and p.grad is None for p in c.parameters())
    assert all(torch.equal(frozen[k], v) for k, v in c.state_dict().items())
    # even a loss computed by hand cannot reach them
    with pytest.raises(RuntimeError):
        sum(rep.losses(batch(5)).values()).backward()


def test_observation_side_computed_once_gives_the_same_critic_input():
    """The EMFAC learner writes the observation side into the batch once per update; the
    critic input built from it is the one the builder computes itself, and it follows f_att."""
    from emfac.modules.emfac_critic_inputs import OBS_SIDE, EMFACCriticInput

    n = 5
    c = components(n)
    b = batch(n)
    builder = EMFACCriticInput(c, True, True)
    own = builder(b.clone())["defenders", "critic_input"]
    td = b.clone()
    builder.prepare(td)
    assert OBS_SIDE in td.keys(True)
    torch.testing.assert_close(builder(td)["defenders", "critic_input"], own)
    # a representation step changes f_att: a side computed after it differs
    RepresentationLoss(c, lr=0.1, freeze_after=None)(b)
    again = b.clone()
    builder.prepare(again)
    assert not torch.allclose(again.get(OBS_SIDE), td.get(OBS_SIDE))
    with torch.no_grad():
        w = topk_softmax(c.attention.scores(b[OBS]), 0.3, c.neighbourhood.mask(b[OBS]))
    torch.testing.assert_close(again.get(OBS_SIDE), c.neighbourhood.weight_observation(b[OBS], w))

def test_every_and_state_dict_roundtrip():
    c = components(3)
    rep = RepresentationLoss(c, freeze_after=10, every=2)
    outs = [rep(batch(3, seed=s)) for s in range(4)]
    assert [bool(o) for o in outs] == [True, False, True, False] and rep.steps == 2
    sd = copy.deepcopy(rep.state_dict())
    # the modules it trains are their owner's (the EMFAC learner saves them): the loss's
    # state is its counters and its optimiser only
    assert list(sd) == ["_extra_state"]
    rep2 = RepresentationLoss(components(3), freeze_after=10, every=2)
    rep2.load_state_dict(sd)
    assert rep2.steps == 2 and rep2.calls == 4
    m1, m2 = rep.optimizer.state_dict()["state"], rep2.optimizer.state_dict()["state"]
    assert m1.keys() == m2.keys()
    for k in m1:
        assert torch.equal(m1[k]["exp_avg"], m2[k]["exp_avg"])


def test_nograd_wrapper_hides_parameters():
    c = components(4)
    wrapped = NoGrad(c.attention)
    assert list(wrapped.parameters()) == [] and copy.deepcopy(wrapped).module is c.attention
    td = wrapped(TensorDict({OBS: batch(4)[OBS]}, [32]))
    assert not td["defenders", "attention_scores"].requires_grad


def _cfg(n, name, **emfac):
    """The emfac recipe at n per side with the ``name`` critic input, small networks and the
    ``algo.emfac`` settings ``emfac``."""
    from omegaconf import OmegaConf

    from emfac.recipes import compose

    cfg = compose(f"emfac_{n}v{n}", [f"algo.critic_input={name}", "algo.hidden=[16,16]",
                                     "algo.policy_delay=1"])
    return OmegaConf.merge(cfg, {"algo": {"emfac": {**SMALL, **emfac}}})


@pytest.mark.parametrize("own_slot", ["high_level", "raw"])
@pytest.mark.parametrize("name", list(VARIANTS))
def test_critic_loss_never_changes_encoder_or_attention(name, own_slot):
    """TD3 on the real environment: the critic and actor steps leave E_a, f_att untouched,
    while the actor still gets a policy gradient (through E_a with the ``high_level`` slot)."""
    from perimeter_defense import PerimeterDefenseEnv

    from emfac.envs import env_info
    from emfac.losses import td3_loss
    from emfac.modules.actors import mlp_actor
    from emfac.modules.critics import make_qvalue

    torch.manual_seed(0)
    n = 3
    env = PerimeterDefenseEnv(n, batch_size=(8,), seed=0)
    info = env_info(env)
    cfg = _cfg(n, name, critic_own_action=own_slot)
    actor = mlp_actor(info, cfg)
    c = EMFACComponents.from_info(info, cfg)
    qvalue = make_qvalue(info, cfg, CRITIC_INPUTS[name](info, cfg, components=c))
    assert qvalue[0].out_dim == info["obs_dim"] + (4 if own_slot == "high_level" else 2) + 4
    loss = td3_loss(actor, qvalue, info["action_spec"], cfg)
    own = {id(p) for p in c.parameters()}
    assert not own & {id(p) for p in loss.module.parameters()}
    assert not own & {id(p) for p in loss.critic_params + loss.actor_params}
    td = env.rollout(4, break_when_any_done=False).reshape(-1)
    before = snapshot(c)
    critic_opt = torch.optim.Adam(loss.critic_params, lr=1e-2)
    actor_opt = torch.optim.Adam(loss.actor_params, lr=1e-2)
    for _ in range(3):
        critic_opt.zero_grad()
        loss.value_loss(td).backward()
        critic_opt.step()
        actor_opt.zero_grad()
        loss.actor_loss(td).backward()
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.actor_params)
        actor_opt.step()
    assert all(p.grad is None for p in c.parameters())
    assert all(torch.equal(before[k], v) for k, v in c.state_dict().items())


# -- critic inputs --------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [2, 5])
def test_ablations_differ_from_emfac_exactly_where_the_table_says(n):
    g = torch.Generator().manual_seed(n)
    B, h = 16, 4
    obs, types = synthetic_obs(B, n, g)
    action = torch.rand(B, n, 2, generator=g) * 2 - 1
    info = {"n_agents": n, "obs_dim": obs.shape[-1], "action_dim": 2,
            "obs_layout": default_layout(n)}
    # the paper's own-action slot, a_hat_i
    cfg = _cfg(n, "emfac", critic_own_action="high_level")
    c = EMFACComponents.from_info(info, cfg)
    builders = {name: CRITIC_INPUTS[name](info, cfg, components=c) for name in VARIANTS}
    assert all(b.components is c for b in builders.values())  # one shared container
    td = TensorDict({OBS: obs, ACTION: action}, [B])
    x = {name: b(td.clone())["defenders", "critic_input"] for name, b in builders.items()}
    o = obs.shape[-1]
    for name, b in builders.items():
        assert b.out_dim == o + 2 * h and x[name].shape == (B, n, o + 2 * h)
    # independent references
    with torch.no_grad():
        a_hat = c.encoder.encode(action, types)
        w = topk_softmax(c.attention.scores(obs), 0.3)
    s_hat = c.neighbourhood.weight_observation(obs, w)
    ma_w, ma_u = mean_over_neighbours(a_hat, w), mean_over_neighbours(a_hat)
    parts = lambda t: (t[..., :o], t[..., o:o + h], t[..., o + h:])
    expect = {"emfac": (s_hat, ma_w), "emfac_wo_att_s": (obs, ma_w),
              "emfac_wo_att_a": (s_hat, ma_u), "emfac_wo_att_as": (obs, ma_u)}
    for name, (s, ma) in expect.items():
        got_s, got_a, got_ma = parts(x[name])
        torch.testing.assert_close(got_s, s)
        torch.testing.assert_close(got_a, a_hat)
        torch.testing.assert_close(got_ma, ma)
        # outside the others' triples the observation part is the raw observation
        others = default_layout(n)["others"]
        torch.testing.assert_close(got_s[..., :others.start], obs[..., :others.start])
        torch.testing.assert_close(got_s[..., others.stop:], obs[..., others.stop:])
    e = parts(x["emfac"])
    if n == 2:
        # one other agent, kept with weight 1: every variant coincides (docs/emfac.md)
        for name in VARIANTS:
            torch.testing.assert_close(x[name], x["emfac"])
    else:
        differs = lambda a, b: not torch.allclose(a, b)
        s_, _, ma_ = parts(x["emfac_wo_att_s"])
        assert differs(s_, e[0]) and torch.equal(ma_, e[2])
        s_, _, ma_ = parts(x["emfac_wo_att_a"])
        assert torch.equal(s_, e[0]) and differs(ma_, e[2])
        s_, _, ma_ = parts(x["emfac_wo_att_as"])
        assert differs(s_, e[0]) and differs(ma_, e[2])


def test_raw_own_action_and_no_mean_action_change_only_their_slots():
    n, B, h = 5, 16, 4
    g = torch.Generator().manual_seed(7)
    obs, _ = synthetic_obs(B, n, g)
    action = (torch.rand(B, n, 2, generator=g) * 2 - 1).requires_grad_()
    info = {"n_agents": n, "obs_dim": obs.shape[-1], "action_dim": 2,
            "obs_layout": default_layout(n)}
    from omegaconf import OmegaConf

    def emfac_input(cfg):
        torch.manual_seed(0)  # the same E_a and f_att weights each time
        c = EMFACComponents.from_info(info, cfg)
        return CRITIC_INPUTS["emfac"](info, cfg, components=c)

    paper = emfac_input(_cfg(n, "emfac", critic_own_action="high_level"))
    raw_cfg = _cfg(n, "emfac", critic_own_action="raw")
    raw = emfac_input(raw_cfg)
    o = obs.shape[-1]
    assert raw.out_dim == o + 2 + h
    x_paper = paper.components.critic_input(obs, action, True, True)
    x_raw = raw.components.critic_input(obs, action, True, True)
    assert x_raw.shape == (B, n, o + 2 + h)
    torch.testing.assert_close(x_raw[..., :o], x_paper[..., :o])
    torch.testing.assert_close(x_raw[..., o:o + 2], action)          # a_i itself
    torch.testing.assert_close(x_raw[..., o + 2:], x_paper[..., o + h:])  # sum_j w'_ij a_hat_j
    # the own slot's gradient reaches each agent's own action one to one
    (grad,) = torch.autograd.grad(x_raw[..., o:o + 2].sum(), action)
    torch.testing.assert_close(grad, torch.ones_like(action))
    with pytest.raises(ValueError, match="critic_own_action"):
        components(n, critic_own_action="both")
    # without the mean part the input ends after the own action
    bare_cfg = OmegaConf.merge(raw_cfg, {"algo": {"emfac": {"critic_mean_action": "none"}}})
    bare = emfac_input(bare_cfg)
    assert bare.out_dim == o + 2
    torch.testing.assert_close(bare.components.critic_input(obs, action, True, True),
                               x_raw[..., :o + 2])
    with pytest.raises(ValueError, match="critic_mean_action"):
        components(n, critic_mean_action="per_type")


def test_tensordict_modules_compose():
    n = 4
    c = components(n)
    b = batch(n)
    types = types_from_obs(b[OBS])
    td = TensorDict({OBS: b[OBS], ACTION: b[ACTION], ("defenders", "dynamics_type"): types}, [32])
    td = c.attention(td)
    td = TopKAttention(0.5)(td)
    td = c.encoder(td)
    td = MeanHighLevelAction(weights_key=("defenders", "attention_weights"))(td)
    td = c.state_decoder(td)
    assert td["defenders", "next_observation_pred"].shape == b[OBS].shape
    x = c.critic_input(b[OBS], b[ACTION], True, True)
    torch.testing.assert_close(x[..., -4:], td["defenders", "mean_high_action"])


def test_encoder_type_embedding_and_config_errors():
    enc = HighLevelActionEncoder(type_encoding="embedding")
    a, t = torch.rand(3, 5, 2), torch.randint(0, 16, (3, 5))
    torch.testing.assert_close(enc.encode(a, t), enc.encode_detached(a, t))
    with pytest.raises(ValueError):
        HighLevelActionEncoder(type_encoding="nope")
    from omegaconf import OmegaConf

    with pytest.raises(KeyError, match="atention_rate"):
        emfac_config(OmegaConf.create({"algo": {"emfac": {"atention_rate": 0.1}}}))
    assert emfac_config(None)["high_action_dim"] == 4


def test_the_mean_field_counts_the_games_types():
    from omegaconf import OmegaConf
    from perimeter_defense.dynamics import N_TYPES

    from emfac.modules.high_level_action import N_TYPES as emfac_types
    from emfac.modules.mean_field import mean_field_config
    from emfac.modules.mlp import TypeOneHot

    assert emfac_types == TypeOneHot(8).n_types == mean_field_config(None)["n_types"] == N_TYPES
    with pytest.raises(ValueError, match="N_TYPES"):
        mean_field_config(OmegaConf.create({"algo": {"mean_field": {"n_types": 8}}}))


# -- docs/plugins.md --------------------------------------------------------------------------
def test_plugins_snippet_runs(capsys):
    text = (ROOT / "docs" / "plugins.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.DOTALL).group(1)
    exec(compile(code, "docs/plugins.md", "exec"), {"__name__": "plugins_snippet"})  # noqa: S102
    assert "8 updates" in capsys.readouterr().out


def test_attention_scores_equal_the_scorer_on_each_pair():
    """The split first layer is the scorer MLP applied to [triple_ik, own_i], pair by pair,
    with the same gradients (f_att is trained through these scores)."""
    n = 4
    c = components(n)
    obs, _ = synthetic_obs(8, n, torch.Generator().manual_seed(3))
    nb = c.neighbourhood
    tri, own = nb.blocks(obs), nb.own(obs)
    want = torch.stack([torch.stack([c.attention.scorer(torch.cat([tri[:, i, k], own[:, i]], -1))
                                     .squeeze(-1) for k in range(n - 1)], -1)
                        for i in range(n)], -2)
    got = c.attention.scores(obs)
    torch.testing.assert_close(got, want)
    params = list(c.attention.scorer.parameters())
    weights = torch.randn(got.shape, generator=torch.Generator().manual_seed(4))
    for a, b in zip(torch.autograd.grad((got * weights).sum(), params),
                    torch.autograd.grad((want * weights).sum(), params), strict=True):
        torch.testing.assert_close(a, b)
