"""EMFAC's agent-level attention (paper Section IV-B and IV-C).

* ``AgentAttention`` f_att: observation ``(*B, n, o)`` -> one score per other agent
  ``(*B, n, n-1)`` (and the neighbour mask). A single scorer MLP, shared by all agents, maps
  ``[other-agent triple (3), own features (self, target, extras)]`` to a scalar, vectorised
  over the ``n-1`` blocks, so the same weights work for any number of agents.
* ``RewardDecoder`` D_R: (attention-weighted observation, own action) -> predicted reward
  ``(*B, n, 1)``; trained with the MSE loss (Eq. L2).
* ``topk_softmax`` / ``TopKAttention``: keep the ``n_kept(k, n-1)`` highest-scoring
  neighbours and softmax over the kept scores only; every other weight is exactly 0.
* ``AttentionWeightedObservation``: s_hat_i = (s_i-other, s_i-agent * w'_i).
* ``NoGrad``: runs a module trained elsewhere inside another network (a critic) without
  registering its parameters there and without any gradient reaching them.

See docs/emfac.md for the equations and the choices where the paper is loose.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModuleBase
from torch import nn

from emfac.modules.high_level_action import (
    ACTION,
    NEIGHBOUR_MASK,
    OBS,
    OTHER_DIM,
    Neighbourhood,
    make_mlp,
    n_kept,
)

SCORES = ("defenders", "attention_scores")
WEIGHTS = ("defenders", "attention_weights")
ATT_OBS = ("defenders", "attended_observation")
REWARD_PRED = ("defenders", "reward_pred")


def masked_softmax(scores: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Softmax over the ``True`` entries of the last dim; 0 elsewhere; all 0 for an empty row."""
    s = scores.masked_fill(~mask, float("-inf"))
    w = torch.softmax(s, -1)
    return torch.where(mask, w, torch.zeros_like(w))


def topk_softmax(scores: torch.Tensor, rate: float, mask: torch.Tensor | None = None,
                 min_keep: int = 1) -> torch.Tensor:
    """w'_i = softmax over the top-``n_kept(rate, n-1)`` scores of row i, 0 for the rest.

    ``scores``: ``(*B, n, n-1)``; ``mask``: the neighbours (others are never kept; a row with
    fewer neighbours than the count keeps all of them). ``rate = 0`` keeps no agent (all
    weights 0); ``rate = 1`` keeps every neighbour (a dense softmax). The kept weights of a row
    sum to 1 (0 when nothing is kept).
    """
    if mask is None:
        mask = torch.ones_like(scores, dtype=torch.bool)
    K = n_kept(rate, scores.shape[-1], min_keep)
    if K == 0:
        return torch.zeros_like(scores)
    s = scores.masked_fill(~mask, float("-inf"))
    top, idx = s.topk(K, dim=-1)
    # softmax over the K kept scores only; a kept -inf (fewer neighbours than K) gets 0, and
    # a row with no neighbour at all gets 0 everywhere (softmax of all -inf is NaN)
    w = torch.softmax(top, -1).nan_to_num(0.0)
    return torch.zeros_like(scores).scatter_(-1, idx, w)


class AgentAttention(TensorDictModuleBase):
    """f_att: one score per other agent from the observation, for any number of agents.

    Args:
        neighbourhood: where the others' blocks are and who is a neighbour.
        obs_dim: o.
        hidden: the scorer MLP's hidden sizes.
        in_keys: ``[observation]``; out_keys: ``[attention_scores, neighbour_mask]``.

    ``scores(obs)`` ``(*B, n, n-1)`` (raw), ``dense_weights(obs)`` (masked softmax over the
    neighbours: what the reward decoder is trained on).
    """

    def __init__(self, neighbourhood: Neighbourhood, obs_dim: int,
                 hidden: Sequence[int] = (32,), in_keys=(OBS,),
                 out_keys=(SCORES, NEIGHBOUR_MASK)):
        super().__init__()
        self.in_keys, self.out_keys = list(in_keys), list(out_keys)
        self.nb = neighbourhood
        own_dim = obs_dim - OTHER_DIM * (neighbourhood.n - 1)
        self.scorer = make_mlp(OTHER_DIM + own_dim, 1, hidden, lambda: nn.ReLU(inplace=True))

    def scores(self, obs: torch.Tensor) -> torch.Tensor:
        """scorer([triple_ik, own_i]) for every i and k, ``(*B, n, n-1)``.

        The first layer is split (W [t, u] = W_t t + W_u u) so the own-feature part is computed
        once per agent, not once per pair: same function, n-1 times less work there.
        """
        tri = self.nb.triples(obs)  # (*B, n, n-1, 3)
        if tri.shape[-2] == 0:  # a single agent: nobody to score
            return tri.sum(-1)
        first = self.scorer[0]
        w_t, w_u = first.weight[:, :OTHER_DIM], first.weight[:, OTHER_DIM:]
        own = torch.nn.functional.linear(self.nb.own(obs), w_u, first.bias)  # (*B, n, H)
        # one (pairs, 3) x (3, H) matmul over all n (n-1) pairs, then the own part added in
        # place. The triples are a strided slice of the observation; without the reshape
        # (a small copy) matmul falls back to one tiny gemm per row, 10-20x slower.
        H = own.shape[-1]
        h = (tri.reshape(-1, OTHER_DIM) @ w_t.t()).view(*tri.shape[:-1], H)  # (*B, n, n-1, H)
        h += own.unsqueeze(-2)
        return self.scorer[1:](h).squeeze(-1)

    def mask(self, obs: torch.Tensor) -> torch.Tensor:
        return self.nb.mask(obs)

    def dense_weights(self, obs: torch.Tensor) -> torch.Tensor:
        return masked_softmax(self.scores(obs), self.mask(obs))

    def forward(self, td):
        obs = td.get(self.in_keys[0])
        td.set(self.out_keys[0], self.scores(obs))
        if len(self.out_keys) > 1:
            td.set(self.out_keys[1], self.mask(obs))
        return td


class TopKAttention(TensorDictModuleBase):
    """Sparsify scores to the top ``n_kept(rate, n-1)`` neighbours, softmax over the kept.

    in_keys: ``[attention_scores, neighbour_mask]``; out_keys: ``[attention_weights]``.
    """

    def __init__(self, rate: float = 0.3, min_keep: int = 1, in_keys=(SCORES, NEIGHBOUR_MASK),
                 out_keys=(WEIGHTS,)):
        super().__init__()
        self.in_keys, self.out_keys = list(in_keys), list(out_keys)
        self.rate, self.min_keep = float(rate), int(min_keep)

    def forward(self, td):
        mask = td.get(self.in_keys[1]) if len(self.in_keys) > 1 else None
        td.set(self.out_keys[0], topk_softmax(td.get(self.in_keys[0]), self.rate, mask,
                                              self.min_keep))
        return td


class AttentionWeightedObservation(TensorDictModuleBase):
    """s_hat_i = (s_i-other, s_i-agent * w_i): the others' triples scaled by their weights.

    in_keys: ``[observation, attention_weights]``; out_keys: ``[attended_observation]``.
    """

    def __init__(self, neighbourhood: Neighbourhood, in_keys=(OBS, WEIGHTS), out_keys=(ATT_OBS,)):
        super().__init__()
        self.in_keys, self.out_keys = list(in_keys), list(out_keys)
        self.nb = neighbourhood

    def forward(self, td):
        td.set(self.out_keys[0],
               self.nb.weight_observation(td.get(self.in_keys[0]), td.get(self.in_keys[1])))
        return td


class RewardDecoder(TensorDictModuleBase):
    """D_R: (attention-weighted observation, own action) -> predicted reward ``(*B, n, 1)``.

    in_keys: ``[attended_observation, action]``; out_keys: ``[reward_pred]``.
    """

    def __init__(self, obs_dim: int, action_dim: int = 2, hidden: Sequence[int] = (128, 128),
                 in_keys=(ATT_OBS, ACTION), out_keys=(REWARD_PRED,)):
        super().__init__()
        self.in_keys, self.out_keys = list(in_keys), list(out_keys)
        self.net = make_mlp(obs_dim + action_dim, 1, hidden)

    def decode(self, attended_obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([attended_obs, action], -1))

    def forward(self, td):
        td.set(self.out_keys[0], self.decode(td.get(self.in_keys[0]), td.get(self.in_keys[1])))
        return td


def attention_reward_loss(attention: AgentAttention, reward_decoder: RewardDecoder,
                          obs: torch.Tensor, action: torch.Tensor,
                          reward: torch.Tensor) -> torch.Tensor:
    """Eq. L2: MSE(D_R(s_hat_i, a_i), r_i), s_hat_i weighted by f_att's dense (masked) softmax.

    The dense softmax keeps f_att differentiable everywhere; the critic uses the sparse top-k
    of the same scores.
    """
    w = attention.dense_weights(obs)
    pred = reward_decoder.decode(attention.nb.weight_observation(obs, w), action)
    return torch.nn.functional.mse_loss(pred, reward)


class _SharedRef:
    """Holds a module without registering it; deep copies share it (never duplicate it)."""

    def __init__(self, obj):
        self.obj = obj

    def __deepcopy__(self, memo):
        return self


class NoGrad(TensorDictModuleBase):
    """Run ``module`` (trained elsewhere) under ``torch.no_grad`` inside another network.

    Its parameters are not registered on this wrapper, so a TorchRL loss built around the
    enclosing network (e.g. ``TD3Loss``'s critic) neither copies them into its functional
    parameters nor optimises them, and no gradient ever reaches them. Use it for inputs that
    need no gradient (attention scores from the observation); for a module of the *action*
    use detached parameters instead (``HighLevelActionEncoder.encode_detached``).
    """

    def __init__(self, module: TensorDictModuleBase):
        super().__init__()
        self._ref = _SharedRef(module)
        self.in_keys, self.out_keys = list(module.in_keys), list(module.out_keys)

    @property
    def module(self):
        return self._ref.obj

    def forward(self, td):
        with torch.no_grad():
            return self.module(td)


__all__ = [
    "ATT_OBS", "REWARD_PRED", "SCORES", "WEIGHTS", "AgentAttention",
    "AttentionWeightedObservation", "NoGrad", "RewardDecoder", "TopKAttention",
    "attention_reward_loss", "masked_softmax", "topk_softmax",
]
