"""EMFAC's agent-level attention (paper Section IV-B and IV-C).

* ``AgentAttention`` f_att: observation ``(*B, n, o)`` -> one score per other agent
  ``(*B, n, n-1)`` (and the neighbour mask). A single scorer MLP, shared by all agents, maps
  ``[other-agent block (w), own features (everything else)]`` to a scalar, vectorised over
  the ``n-1`` blocks, so the same weights work for any number of agents. Where the blocks
  sit, their width w and who is a neighbour come from a
  :class:`~emfac.modules.high_level_action.Neighbourhood` (this game: w = 3, distance first).
* ``RewardDecoder`` D_R: (attention-weighted observation, own action) -> predicted reward
  ``(*B, n, 1)``; trained with the MSE loss (Eq. L2).
* ``topk_softmax`` / ``TopKAttention``: keep the ``n_kept(k, n-1)`` highest-scoring
  neighbours and softmax over the kept scores only; every other weight is exactly 0.
* ``AttentionWeightedObservation``: s_hat_i = (s_i-other, s_i-agent * w'_i).
* ``NoGrad``: runs a module trained elsewhere inside another network (a critic) without
  registering its parameters there and without any gradient reaching them.

Every module's default keys are ``(group, name)`` (:class:`GroupKeys`): the group of the
neighbourhood for the modules that take one, ``group=`` (default ``"defenders"``) for the
others.

See docs/emfac.md for the equations and the choices where the paper is loose.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModuleBase
from torch import nn

from emfac.modules.borrowed import Borrowed
from emfac.modules.high_level_action import (
    DEFAULT_GROUP,
    GroupKeys,
    Neighbourhood,
    make_mlp,
    n_kept,
)
from emfac.modules.pair_scores import pair_scores

_KEYS = GroupKeys(DEFAULT_GROUP)
SCORES = _KEYS.attention_scores
WEIGHTS = _KEYS.attention_weights
ATT_OBS = _KEYS.attended_observation
REWARD_PRED = _KEYS.reward_pred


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
        neighbourhood: where the others' blocks are, their width w, who is a neighbour, and
            the group whose keys are the defaults.
        obs_dim: o.
        hidden: the scorer MLP's hidden sizes.
        compiled: score the pairs with fused compiled kernels
            (:func:`~emfac.modules.pair_scores.pair_scores`; one hidden layer only).
        in_keys: ``[observation]`` (+ the neighbourhood's ``mask_key`` when it has one);
            out_keys: ``[attention_scores, neighbour_mask]`` (the mask as bool
            ``(*B, n, n-1)`` in the blocks' order, whatever the neighbourhood's mode).

    ``scores(obs)`` ``(*B, n, n-1)`` (raw), ``dense_weights(obs)`` (masked softmax over the
    neighbours: what the reward decoder is trained on).

    Five defenders in this game's layout (``obs_dim`` 24), a batch of 8:

    >>> from tensordict import TensorDict
    >>> att = AgentAttention(Neighbourhood(5), obs_dim=24)
    >>> td = att(TensorDict({("defenders", "observation"): torch.rand(8, 5, 24)}, [8]))
    >>> td["defenders", "attention_scores"].shape, td["defenders", "neighbour_mask"].dtype
    (torch.Size([8, 5, 4]), torch.bool)
    >>> w = att.dense_weights(td["defenders", "observation"])
    >>> w.shape, torch.allclose(w.sum(-1), torch.ones(8, 5))
    (torch.Size([8, 5, 4]), True)
    """

    def __init__(self, neighbourhood: Neighbourhood, obs_dim: int,
                 hidden: Sequence[int] = (32,), in_keys=None, out_keys=None,
                 compiled: bool = False):
        super().__init__()
        if compiled and len(hidden) != 1:
            raise ValueError(f"a compiled f_att scorer has one hidden layer, not {list(hidden)} "
                             f"(algo.emfac.attention_hidden under algo.emfac.pair_kernels=fused)")
        self.compiled = bool(compiled)
        k = neighbourhood.keys
        self.in_keys = list(in_keys or (k.observation,))
        if neighbourhood.mask_key is not None and neighbourhood.mask_key not in self.in_keys:
            self.in_keys.append(neighbourhood.mask_key)
        self.out_keys = list(out_keys or (k.attention_scores, k.neighbour_mask))
        self.nb = neighbourhood
        self.other_dim = w = neighbourhood.other_dim
        own_dim = obs_dim - w * (neighbourhood.n - 1)
        if own_dim < 0:
            raise ValueError(f"obs_dim {obs_dim} is smaller than the others' blocks")
        self.scorer = make_mlp(w + own_dim, 1, hidden, lambda: nn.ReLU(inplace=True))

    def scores(self, obs: torch.Tensor) -> torch.Tensor:
        """scorer([block_ik, own_i]) for every i and k, ``(*B, n, n-1)``.

        The first layer is split (W [t, u] = W_t t + W_u u) so the own-feature part is computed
        once per agent, not once per pair: same function, n-1 times less work there.
        """
        blk = self.nb.blocks(obs)  # (*B, n, n-1, w)
        if blk.shape[-2] == 0:  # a single agent: nobody to score
            return blk.sum(-1)
        w = self.other_dim
        first = self.scorer[0]
        w_t, w_u = first.weight[:, :w], first.weight[:, w:]
        own = torch.nn.functional.linear(self.nb.own(obs), w_u, first.bias)  # (*B, n, H)
        if self.compiled:
            last = self.scorer[-1]
            return pair_scores(blk, own, w_t, last.weight[0], last.bias)
        # one linear map over all n (n-1) pairs, then the own part added in place. linear
        # takes the blocks as the strided slice of the observation they are; a reshape to
        # (pairs, w) before ``@`` costs a copy and a backward twice as slow (docs/performance.md)
        h = torch.nn.functional.linear(blk, w_t)  # (*B, n, n-1, H)
        h += own.unsqueeze(-2)
        return self.scorer[1:](h).squeeze(-1)

    def mask(self, obs: torch.Tensor, td=None) -> torch.Tensor:
        """The neighbours ``(*B, n, n-1)`` bool; ``td`` is read when the mask is a key."""
        return self.nb.mask(obs, td)

    def dense_weights(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Masked softmax of the scores over the neighbours (``mask``: the neighbourhood's
        when ``None``; required when the neighbourhood reads its mask from a key)."""
        return masked_softmax(self.scores(obs), self.mask(obs) if mask is None else mask)

    def forward(self, td):
        obs = td.get(self.in_keys[0])
        td.set(self.out_keys[0], self.scores(obs))
        if len(self.out_keys) > 1:
            td.set(self.out_keys[1], self.mask(obs, td))
        return td


class TopKAttention(TensorDictModuleBase):
    """Sparsify scores to the top ``n_kept(rate, n-1)`` neighbours, softmax over the kept.

    in_keys: ``[attention_scores, neighbour_mask]`` (only the scores: every other agent may
    be kept); out_keys: ``[attention_weights]``; by default under ``group``.

    Rate 0.5 of 4 others keeps 2 per agent, whose weights sum to 1:

    >>> from tensordict import TensorDict
    >>> td = TensorDict({("defenders", "attention_scores"): torch.randn(8, 5, 4),
    ...                  ("defenders", "neighbour_mask"): torch.ones(8, 5, 4, dtype=torch.bool)},
    ...                 [8])
    >>> w = TopKAttention(rate=0.5)(td)["defenders", "attention_weights"]
    >>> w.shape, (w > 0).sum(-1).unique().tolist(), torch.allclose(w.sum(-1), torch.ones(8, 5))
    (torch.Size([8, 5, 4]), [2], True)
    """

    def __init__(self, rate: float = 0.3, min_keep: int = 1, in_keys=None, out_keys=None,
                 group: str = DEFAULT_GROUP):
        super().__init__()
        k = GroupKeys(group)
        self.in_keys = list(in_keys or (k.attention_scores, k.neighbour_mask))
        self.out_keys = list(out_keys or (k.attention_weights,))
        self.rate, self.min_keep = float(rate), int(min_keep)

    def forward(self, td):
        mask = td.get(self.in_keys[1]) if len(self.in_keys) > 1 else None
        td.set(self.out_keys[0], topk_softmax(td.get(self.in_keys[0]), self.rate, mask,
                                              self.min_keep))
        return td


class AttentionWeightedObservation(TensorDictModuleBase):
    """s_hat_i = (s_i-other, s_i-agent * w_i): the others' blocks scaled by their weights.

    in_keys: ``[observation, attention_weights]``; out_keys: ``[attended_observation]``
    ``(*B, n, o)``; by default under the neighbourhood's group.
    """

    def __init__(self, neighbourhood: Neighbourhood, in_keys=None, out_keys=None):
        super().__init__()
        k = neighbourhood.keys
        self.in_keys = list(in_keys or (k.observation, k.attention_weights))
        self.out_keys = list(out_keys or (k.attended_observation,))
        self.nb = neighbourhood

    def forward(self, td):
        td.set(self.out_keys[0],
               self.nb.weight_observation(td.get(self.in_keys[0]), td.get(self.in_keys[1])))
        return td


class RewardDecoder(TensorDictModuleBase):
    """D_R: (attention-weighted observation, own action) -> predicted reward ``(*B, n, 1)``.

    in_keys: ``[attended_observation, action]``; out_keys: ``[reward_pred]``; by default
    under ``group``.
    """

    def __init__(self, obs_dim: int, action_dim: int = 2, hidden: Sequence[int] = (128, 128),
                 in_keys=None, out_keys=None, group: str = DEFAULT_GROUP):
        super().__init__()
        k = GroupKeys(group)
        self.in_keys = list(in_keys or (k.attended_observation, k.action))
        self.out_keys = list(out_keys or (k.reward_pred,))
        self.net = make_mlp(obs_dim + action_dim, 1, hidden)

    def decode(self, attended_obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([attended_obs, action], -1))

    def forward(self, td):
        td.set(self.out_keys[0], self.decode(td.get(self.in_keys[0]), td.get(self.in_keys[1])))
        return td


def attention_reward_loss(attention: AgentAttention, reward_decoder: RewardDecoder,
                          obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor,
                          mask: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. L2: MSE(D_R(s_hat_i, a_i), r_i), s_hat_i weighted by f_att's dense (masked) softmax.

    The dense softmax keeps f_att differentiable everywhere; the critic uses the sparse top-k
    of the same scores. ``mask``: the neighbours ``(*B, n, n-1)``, when the neighbourhood
    reads them from a key (``Neighbourhood.mask(obs, td)``); ``None`` computes them.
    """
    w = attention.dense_weights(obs, mask)
    pred = reward_decoder.decode(attention.nb.weight_observation(obs, w), action)
    return torch.nn.functional.mse_loss(pred, reward)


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
        self._module = Borrowed(module)
        self.in_keys, self.out_keys = list(module.in_keys), list(module.out_keys)

    @property
    def module(self):
        return self._module.module

    def forward(self, td):
        with torch.no_grad():
            return self.module(td)


__all__ = [
    "ATT_OBS", "REWARD_PRED", "SCORES", "WEIGHTS", "AgentAttention",
    "AttentionWeightedObservation", "NoGrad", "RewardDecoder", "TopKAttention",
    "attention_reward_loss", "masked_softmax", "topk_softmax",
]
