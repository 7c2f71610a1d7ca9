"""EMFAC's attention as a plug-in for any observation layout.

* On this game, with the defaults, the modules equal an independent plain-torch reference of
  the game's layout (3-wide blocks with the distance first, the far-distance marker, the
  radius, top-k softmax) on observations from the environment.
* On another layout (4-wide blocks, group ``"agents"``), for each way of telling a neighbour:
  shapes, keys, top-k counts, weights summing to 1 over the kept neighbours, mask semantics,
  and no gradient reaching the modules through ``NoGrad``.
* The VMAS example of docs/plugins.md runs as it is.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from test_emfac_modules import one_thread  # noqa: F401  (autouse: one torch thread)
from torch import nn

from emfac.modules.attention import (
    AgentAttention,
    AttentionWeightedObservation,
    NoGrad,
    RewardDecoder,
    TopKAttention,
    attention_reward_loss,
)
from emfac.modules.high_level_action import (
    BlockNorm,
    GroupKeys,
    HighLevelActionEncoder,
    MeanHighLevelAction,
    Neighbourhood,
    n_kept,
)

ROOT = Path(__file__).resolve().parent.parent
D = GroupKeys("defenders")
A = GroupKeys("agents")


# -- an independent reference of the game's behaviour, in plain torch ----------------------------
def ref_mlp(x, layers):
    """``layers``: [(W, b), ...] of a Linear-ReLU-...-Linear stack."""
    for i, (w, b) in enumerate(layers):
        x = x @ w.t() + b
        if i < len(layers) - 1:
            x = x.clamp(min=0)
    return x


def linear_layers(seq: nn.Sequential):
    return [(m.weight.detach(), m.bias.detach()) for m in seq if isinstance(m, nn.Linear)]


def ref_others(n):
    """``(n, n-1)``: the agents in agent i's others blocks, in the environment's order."""
    return torch.tensor([[j for j in range(n) if j != i] for i in range(n)])


def ref_topk(scores, mask, rate):
    """Keep the ``floor(rate (n-1))`` (>= 1) best-ranked neighbours, softmax over them."""
    n1 = scores.shape[-1]
    K = min(max(int(rate * n1 + 1e-9), 1), n1)
    ranked = scores.masked_fill(~mask, float("-inf")).argsort(-1, descending=True)
    rank = ranked.argsort(-1)  # 0 for the best
    keep = (rank < K) & mask
    s = scores.masked_fill(~keep, float("-inf"))
    e = (s - s.amax(-1, keepdim=True).clamp(min=-1e30)).exp().masked_fill(~keep, 0.0)
    return e / e.sum(-1, keepdim=True).clamp(min=1e-30)


def game_reference(obs, action, types, att, enc, radius, rate=0.3):
    """The game's modules as they were written for this layout: self (9), n-1 triples
    (distance, relative pitch, relative yaw), target (3); a done agent at distance 5.0."""
    n = obs.shape[-2]
    tri = obs[..., 9:9 + 3 * (n - 1)].reshape(*obs.shape[:-1], n - 1, 3)
    own = torch.cat([obs[..., :9], obs[..., 9 + 3 * (n - 1):]], -1)
    pairs = torch.cat([tri, own.unsqueeze(-2).expand(*tri.shape[:-1], own.shape[-1])], -1)
    scores = ref_mlp(pairs, linear_layers(att.scorer)).squeeze(-1)
    d = tri[..., 0]
    mask = d < 5.0 - 1e-6
    if radius is not None:
        mask = mask & (d <= radius)
    w = ref_topk(scores, mask, rate)
    dense = scores.masked_fill(~mask, float("-inf")).softmax(-1).nan_to_num(0.0)
    attended = torch.cat([obs[..., :9], (tri * w.unsqueeze(-1)).flatten(-2),
                          obs[..., 9 + 3 * (n - 1):]], -1)
    onehot = torch.nn.functional.one_hot(types, 16).float()
    a_hat = ref_mlp(torch.cat([action, onehot], -1), linear_layers(enc.net))
    others = a_hat[..., ref_others(n), :]  # (*B, n, n-1, h)
    m = mask.unsqueeze(-1).float()
    mean_u = (others * m).sum(-2) / m.sum(-2).clamp(min=1)
    mean_w = (others * w.unsqueeze(-1)).sum(-2)
    return {"attention_scores": scores, "neighbour_mask": mask, "attention_weights": w,
            "attended_observation": attended, "high_action": a_hat, "mean_u": mean_u,
            "mean_high_action": mean_w, "dense": dense}


@pytest.fixture(scope="module")
def game_batch():
    """5v5 observations after random actions, late enough that some defenders are spent."""
    from perimeter_defense import PerimeterDefenseEnv

    env = PerimeterDefenseEnv(5, batch_size=(8,), seed=7)
    torch.manual_seed(7)
    td = env.rollout(90, break_when_any_done=False)[:, 70:].reshape(-1)
    return env, td


@pytest.mark.parametrize("radius", [None, 1.0])
def test_game_defaults_equal_the_reference(game_batch, radius):
    env, roll = game_batch
    obs, action = roll[D.observation], roll[D.action]
    types = roll[D.dynamics_type]
    d = obs[..., env.obs_layout["others"]][..., 0::3]
    assert (d >= 5.0 - 1e-6).any() and (d < 1.0).any()  # spent defenders and close ones
    torch.manual_seed(123)
    nb = Neighbourhood(5, env.obs_layout, radius=radius)
    att = AgentAttention(nb, env.obs_dim, hidden=[32])
    enc = HighLevelActionEncoder(2, 4, hidden=[32, 32])
    td = TensorDict({D.observation: obs, D.action: action, D.dynamics_type: types},
                    [obs.shape[0]])
    td = NoGrad(att)(td)
    td = TopKAttention(0.3)(td)
    td = AttentionWeightedObservation(nb)(td)
    td = enc(td)
    td = MeanHighLevelAction(out_keys=[D.key("mean_u")])(td)
    td = MeanHighLevelAction(weights_key=D.attention_weights)(td)
    ref = game_reference(obs, action, types, att, enc, radius)
    for name, want in ref.items():
        got = att.dense_weights(obs) if name == "dense" else td[D.key(name)]
        if want.dtype == torch.bool:
            assert torch.equal(got, want), name
        else:
            torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6, msg=name)
    # the game's layout spelt out gives the same neighbourhood as the defaults
    spelt = Neighbourhood(5, 9, 3, distance=0, radius=radius, far_distance=5.0,
                          group="defenders")
    assert torch.equal(spelt.mask(obs), nb.mask(obs)) and torch.equal(spelt.own(obs), nb.own(obs))
    # Eq. L2 on the reference's dense weights
    dec = RewardDecoder(env.obs_dim, 2, hidden=[32])
    reward = roll["next", *D.key("reward")]
    s_hat = torch.cat([obs[..., :9], (nb.blocks(obs) * ref["dense"].unsqueeze(-1)).flatten(-2),
                       obs[..., 21:]], -1)
    want = (ref_mlp(torch.cat([s_hat, action], -1), linear_layers(dec.net)) - reward).pow(2).mean()
    torch.testing.assert_close(attention_reward_loss(att, dec, obs, action, reward), want)


# -- a 4-wide block layout under the group "agents" -----------------------------------------------
PRE, POST, W = 5, 3, 4  # own features before the blocks, after them; block width


def layout_obs(B, n, gen):
    """``(B, n, 5 + 4 (n-1) + 3)``: blocks (relative x, y, a positive range, a velocity) from
    feature 5."""
    obs = torch.randn(B, n, PRE + W * (n - 1) + POST, generator=gen)
    blocks = obs[..., PRE:PRE + W * (n - 1)].unflatten(-1, (n - 1, W))
    blocks[..., :2] = torch.rand(B, n, n - 1, 2, generator=gen) * 3 - 1.5
    blocks[..., 2] = torch.rand(B, n, n - 1, generator=gen) * 4
    obs[..., PRE:PRE + W * (n - 1)] = blocks.flatten(-2)
    return obs


def blocks_of(obs, n):
    return obs[..., PRE:PRE + W * (n - 1)].unflatten(-1, (n - 1, W))


MODES = ["norm_radius", "index_far", "mask_key_by_agent", "mask_key_by_block", "all"]
ENV_MASK = ("agents", "in_range")


def neighbourhood(mode, n):
    kw = {"norm_radius": {"distance": BlockNorm(0, 2), "radius": 1.0, "far_distance": None},
          "index_far": {"distance": 2, "far_distance": 3.0},
          "mask_key_by_agent": {"mask_key": ENV_MASK},
          "mask_key_by_block": {"mask_key": ENV_MASK},
          "all": {"distance": None}}[mode]
    return Neighbourhood(n, PRE, W, group="agents", **kw)


def expected_mask(mode, obs, n, env_mask_agents):
    blocks = blocks_of(obs, n)
    if mode == "norm_radius":
        return blocks[..., :2].pow(2).sum(-1).sqrt() <= 1.0
    if mode == "index_far":
        return blocks[..., 2] < 3.0 - 1e-6
    if mode.startswith("mask_key"):
        return env_mask_agents[..., ref_others(n)].diagonal(dim1=-3, dim2=-2).movedim(-1, -2)
    return torch.ones(blocks.shape[:-1], dtype=torch.bool)


def agent_td(mode, n, B=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = layout_obs(B, n, g)
    env_mask = torch.rand(B, n, n, generator=g) < 0.6  # by agent, diagonal ignored
    td = TensorDict({A.observation: obs, A.action: torch.rand(B, n, 2, generator=g) * 2 - 1,
                     A.dynamics_type: torch.zeros(B, n, dtype=torch.long)}, [B])
    if mode == "mask_key_by_agent":
        td[ENV_MASK] = env_mask
    elif mode == "mask_key_by_block":
        td[ENV_MASK] = env_mask[..., ref_others(n)].diagonal(dim1=-3, dim2=-2).movedim(-1, -2)
    return td, env_mask


def test_the_expected_mask_helper_reads_block_order():
    """block k of agent i is agent k + (k >= i): the by-agent mask row i without column i."""
    n = 4
    m = torch.arange(n * n).reshape(1, n, n)
    got = m[..., ref_others(n)].diagonal(dim1=-3, dim2=-2).movedim(-1, -2)
    assert got[0].tolist() == [[1, 2, 3], [4, 6, 7], [8, 9, 11], [12, 13, 14]]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("n,rate", [(2, 0.3), (6, 0.3), (6, 0.5), (7, 1.0)])
def test_other_layout_modules_for_each_neighbour_mode(mode, n, rate):
    torch.manual_seed(0)
    nb = neighbourhood(mode, n)
    assert nb.mode == ("all" if mode == "all" else "mask_key" if nb.mask_key else "distance")
    obs_dim = PRE + W * (n - 1) + POST
    td, env_mask = agent_td(mode, n)
    obs = td[A.observation]
    B = obs.shape[0]
    att = AgentAttention(nb, obs_dim, hidden=[16])
    if nb.mask_key is not None:
        assert att.in_keys == [A.observation, ENV_MASK]
    td = NoGrad(att)(td)
    td = TopKAttention(rate, group="agents")(td)
    td = AttentionWeightedObservation(nb)(td)
    td = HighLevelActionEncoder(2, 3, n_types=1, hidden=[16], group="agents")(td)
    td = MeanHighLevelAction(weights_key=A.attention_weights, group="agents")(td)
    # keys: everything under "agents"
    assert list(td.keys()) == ["agents"]
    scores, mask, w = td[A.attention_scores], td[A.neighbour_mask], td[A.attention_weights]
    assert scores.shape == w.shape == mask.shape == (B, n, n - 1) and mask.dtype == torch.bool
    assert td[A.attended_observation].shape == (B, n, obs_dim)
    assert td[A.high_action].shape == td[A.mean_high_action].shape == (B, n, 3)
    # mask semantics
    want_mask = expected_mask(mode, obs, n, env_mask)
    assert torch.equal(mask, want_mask)
    if n > 2:
        assert want_mask.any() and (mode == "all" or not want_mask.all())  # both kinds present
    # top-k: min(K, neighbours) kept, summing to 1, only neighbours, the best-scored ones
    K = n_kept(rate, n - 1)
    count = mask.sum(-1)
    assert ((w > 0).sum(-1) == count.clamp(max=K)).all()
    assert not (w[~mask] != 0).any()
    sums = w.sum(-1)
    torch.testing.assert_close(sums, (count > 0).float())
    torch.testing.assert_close(w, ref_topk(scores, mask, rate))
    # the attended observation scales whole blocks; the own part is untouched
    att_obs = td[A.attended_observation]
    torch.testing.assert_close(blocks_of(att_obs, n), blocks_of(obs, n) * w.unsqueeze(-1))
    torch.testing.assert_close(att_obs[..., :PRE], obs[..., :PRE])
    torch.testing.assert_close(att_obs[..., -POST:], obs[..., -POST:])
    # the weighted mean high-level action
    want = (td[A.high_action][..., ref_others(n), :] * w.unsqueeze(-1)).sum(-2)
    torch.testing.assert_close(td[A.mean_high_action], want)


def test_scores_are_the_scorer_on_each_four_wide_pair():
    n = 4
    nb = neighbourhood("norm_radius", n)
    att = AgentAttention(nb, PRE + W * (n - 1) + POST, hidden=[16, 8])
    obs = layout_obs(8, n, torch.Generator().manual_seed(3))
    blk, own = blocks_of(obs, n), torch.cat([obs[..., :PRE], obs[..., -POST:]], -1)
    want = torch.stack([torch.stack([att.scorer(torch.cat([blk[:, i, k], own[:, i]], -1))
                                     .squeeze(-1) for k in range(n - 1)], -1)
                        for i in range(n)], -2)
    torch.testing.assert_close(att.scores(obs), want)


def test_layout_forms_agree_and_bad_layouts_fail():
    n = 5
    sl = slice(PRE, PRE + W * (n - 1))
    obs = layout_obs(4, n, torch.Generator().manual_seed(0))
    forms = [Neighbourhood(n, PRE, W), Neighbourhood(n, sl, W),
             Neighbourhood(n, {"others": sl, "self": slice(0, PRE)}, W)]
    for nb in forms:
        assert nb.others == sl
        torch.testing.assert_close(nb.blocks(obs), blocks_of(obs, n))
        torch.testing.assert_close(nb.own(obs), torch.cat([obs[..., :PRE], obs[..., -POST:]], -1))
    with pytest.raises(ValueError, match="blocks of 4"):
        Neighbourhood(n, slice(PRE, PRE + 3 * (n - 1)), W)
    with pytest.raises(ValueError, match="outside a block"):
        Neighbourhood(n, PRE, W, distance=4)
    with pytest.raises(ValueError, match="mask_key"):
        Neighbourhood(n, PRE, W, mask_key=ENV_MASK, radius=1.0)
    with pytest.raises(TypeError, match="other_dim"):
        Neighbourhood(n, PRE, 1.0)  # a radius where the width goes
    with pytest.raises(TypeError, match="layout"):
        Neighbourhood(n, "others", W)
    with pytest.raises(ValueError, match="pass td"):
        Neighbourhood(n, PRE, W, mask_key=ENV_MASK).mask(obs)
    with pytest.raises(ValueError, match="neighbour mask must be"):
        Neighbourhood(n, PRE, W, mask_key=ENV_MASK).from_agent_mask(torch.ones(4, n, 2))


def test_no_gradient_reaches_the_attention_or_the_encoder_through_a_critic():
    """A critic built on them: its own weights and the action get gradients, they do not."""
    torch.manual_seed(0)
    n = 6
    obs_dim = PRE + W * (n - 1) + POST
    nb = neighbourhood("norm_radius", n)
    att, enc = AgentAttention(nb, obs_dim, hidden=[16]), HighLevelActionEncoder(
        2, 3, n_types=1, hidden=[16], group="agents")

    class CriticInput(nn.Module):  # [s_hat_i, a_hat_i] with E_a's weights detached
        def forward(self, s_hat, action, types):
            return torch.cat([s_hat, enc.encode_detached(action, types)], -1)

    head = nn.Linear(obs_dim + 3, 1)
    critic = TensorDictSequential(
        NoGrad(att), TopKAttention(0.5, group="agents"), AttentionWeightedObservation(nb),
        TensorDictModule(CriticInput(), in_keys=[A.attended_observation, A.action,
                                                 A.dynamics_type], out_keys=[A.key("critic_in")]),
        TensorDictModule(head, in_keys=[A.key("critic_in")], out_keys=[A.key("q")]))
    own = {id(p) for p in [*att.parameters(), *enc.parameters()]}
    assert not own & {id(p) for p in critic.parameters()}
    td, _ = agent_td("norm_radius", n)
    td[A.action].requires_grad_(True)
    action = td[A.action]
    critic(td)[A.key("q")].sum().backward()
    assert all(p.grad is None for p in att.parameters())
    assert all(p.grad is None for p in enc.parameters())
    assert head.weight.grad is not None and head.weight.grad.abs().sum() > 0
    assert action.grad is not None and action.grad.abs().sum() > 0  # the policy gradient path
    assert not td[A.attention_scores].requires_grad


# -- docs/plugins.md: the VMAS example -----------------------------------------------------------
def test_plugins_vmas_snippet_runs(capsys):
    pytest.importorskip("vmas")
    text = (ROOT / "docs" / "plugins.md").read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, re.DOTALL) if "VmasEnv" in b]
    assert len(blocks) == 1
    exec(compile(blocks[0], "docs/plugins.md", "exec"), {"__name__": "plugins_vmas"})  # noqa: S102
    assert "4 updates" in capsys.readouterr().out
