"""EMFAC's high-level action learning (paper Section IV-A): the encoder E_a and the state
decoder D_s, plus the neighbourhood helpers shared with the attention module.

Shapes (``*B`` batch dims, ``n`` agents, ``h`` = ``high_action_dim``, ``o`` = obs dim):

* ``HighLevelActionEncoder`` E_a: raw action ``(*B, n, 2)`` and dynamics type ``(*B, n)``
  (int64, 0..15) -> high-level action ``(*B, n, h)``. ONE network for every agent and every
  type (the type enters as a one-hot or a learnt embedding), so all types land in one space.
* ``mean_over_neighbours``: ``(*B, n, h)`` -> ``(*B, n, h)``, the (optionally weighted) mean
  over each agent's neighbours, vectorised through a fixed ``(n, n-1)`` index table (block
  ``k`` of agent ``i``'s "others" slice is agent ``k + (k >= i)``, the environment's order).
* ``StateDecoder`` D_s: (mean high-level action of the neighbours ``(*B, n, h)``, own
  observation s_t ``(*B, n, o)``) -> predicted own next observation ``(*B, n, o)``,
  parameterised as ``s_t + delta``. Trained with the Huber loss (Eq. L1) by
  :class:`emfac.losses.representation.RepresentationLoss`.

The neighbourhood (:class:`Neighbourhood`) is "all other live defenders" by default; with
``radius`` set, only those whose observed distance is ``<= radius``. A done defender shows
in the others' blocks at ``far_distance`` (5.0, the environment's ``obs_far_distance``) and is
never a neighbour. See docs/emfac.md.
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModuleBase
from torch import nn

OBS = ("defenders", "observation")
ACTION = ("defenders", "action")
DYNAMICS_TYPE = ("defenders", "dynamics_type")
HIGH_ACTION = ("defenders", "high_action")
MEAN_HIGH_ACTION = ("defenders", "mean_high_action")
NEXT_OBS_PRED = ("defenders", "next_observation_pred")
NEIGHBOUR_MASK = ("defenders", "neighbour_mask")

N_TYPES = 16
SELF_DIM = 9
OTHER_DIM = 3
TYPE_INDEX = 8  # own type / 15 in the self block


def default_layout(n: int) -> dict:
    """The environment's default observation layout for ``n`` defenders."""
    o = SELF_DIM + OTHER_DIM * (n - 1)
    return {"self": slice(0, SELF_DIM), "others": slice(SELF_DIM, o),
            "target": slice(o, o + 3)}


def make_mlp(in_dim: int, out_dim: int, hidden: Sequence[int] = (128, 128),
             activation: type = nn.ReLU) -> nn.Sequential:
    dims = [in_dim, *hidden, out_dim]
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(dims)):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


def others_index(n: int, device=None) -> torch.Tensor:
    """``(n, n-1)`` long: block ``k`` of agent ``i``'s others slice is agent ``idx[i, k]``."""
    k = torch.arange(max(n - 1, 0), device=device)
    i = torch.arange(n, device=device).unsqueeze(-1)
    return k + (k >= i).long()


def gather_others(x: torch.Tensor, n: int) -> torch.Tensor:
    """``(*B, n, d)`` -> ``(*B, n, n-1, d)``: for each agent, the other agents' rows in the
    order of its observation's others blocks."""
    return x[..., others_index(n, x.device), :]


def types_from_obs(obs: torch.Tensor, layout: dict | None = None,
                   n_types: int = N_TYPES) -> torch.Tensor:
    """The own dynamics type, read back from the observation (index 8 = type / 15).

    The critic reads the type from the observation so that it needs no key the replay buffer
    does not store (``("next", "defenders", "dynamics_type")`` is not in a sampled batch).
    """
    start = layout["self"].start if layout is not None else 0
    t = torch.round(obs[..., start + TYPE_INDEX] * (n_types - 1)).long()
    return t.clamp(0, n_types - 1)


class Neighbourhood:
    """Where the other agents sit in the observation, and who counts as a neighbour.

    Args:
        n_agents: n.
        layout: ``{"self", "others", "target"[, "extra"]}`` slices (``env.obs_layout``);
            ``None``: :func:`default_layout`.
        radius: ``None`` (default): every other live agent is a neighbour; a float: only
            those whose observed distance is ``<= radius``.
        far_distance: the distance the environment writes for a done agent
            (``obs_far_distance``); agents at or beyond it are never neighbours.
    """

    def __init__(self, n_agents: int, layout: dict | None = None, radius: float | None = None,
                 far_distance: float = 5.0):
        self.n = int(n_agents)
        self.layout = dict(layout) if layout is not None else default_layout(self.n)
        self.radius = None if radius is None else float(radius)
        self.far_distance = float(far_distance)
        sl = self.layout["others"]
        if sl.stop - sl.start != OTHER_DIM * (self.n - 1):
            raise ValueError(f"others slice {sl} does not hold {self.n - 1} triples")

    @property
    def others(self) -> slice:
        return self.layout["others"]

    def triples(self, obs: torch.Tensor) -> torch.Tensor:
        """``(*B, n, o)`` -> ``(*B, n, n-1, 3)`` (distance, relative pitch, relative yaw)."""
        return obs[..., self.others].unflatten(-1, (self.n - 1, OTHER_DIM))

    def own(self, obs: torch.Tensor) -> torch.Tensor:
        """Everything that is not about another agent (self, target, extras): ``(*B, n, o - 3(n-1))``."""
        sl = self.others
        return torch.cat([obs[..., :sl.start], obs[..., sl.stop:]], -1)

    def mask(self, obs: torch.Tensor) -> torch.Tensor:
        """``(*B, n, n-1)`` bool: other agent k is a neighbour of agent i."""
        d = self.triples(obs)[..., 0]
        m = d < self.far_distance - 1e-6
        if self.radius is not None:
            m = m & (d <= self.radius)
        return m

    def weight_observation(self, obs: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """s_hat = (s_other, s_agent * w): the others' triples scaled by ``weights``
        ``(*B, n, n-1)``, every other entry unchanged."""
        sl = self.others
        w = (self.triples(obs) * weights.unsqueeze(-1)).flatten(-2)
        return torch.cat([obs[..., :sl.start], w, obs[..., sl.stop:]], -1)


def mean_over_neighbours(values: torch.Tensor, weights: torch.Tensor | None = None,
                         mask: torch.Tensor | None = None,
                         divide_by_count: bool = False) -> torch.Tensor:
    """Mean of the neighbours' rows, ``(*B, n, h)`` -> ``(*B, n, h)``, no loop over agents.

    * ``weights is None``: the plain mean (1/N_i) sum_{j in N(i)} v_j over the neighbours
      (``mask``; all others when ``mask`` is None); zero when agent i has no neighbour.
    * ``weights`` ``(*B, n, n-1)`` (e.g. the top-k softmax weights, which sum to 1 over the
      kept agents): sum_j w_ij v_j, already a weighted mean. ``divide_by_count=True`` also
      divides by N_i (the paper's Eq. for the attention-weighted mean read literally).
    """
    n = values.shape[-2]
    others = gather_others(values, n)  # (*B, n, n-1, h)
    if mask is None:
        mask = torch.ones(others.shape[:-1], dtype=torch.bool, device=values.device)
    count = mask.sum(-1, keepdim=True).clamp(min=1).to(values.dtype)
    if weights is None:
        return (others * mask.unsqueeze(-1).to(values.dtype)).sum(-2) / count
    out = (others * weights.unsqueeze(-1)).sum(-2)
    return out / count if divide_by_count else out


class HighLevelActionEncoder(TensorDictModuleBase):
    """E_a: (raw action, dynamics type) -> high-level action, one network for all agents.

    Args:
        action_dim: raw action size (2).
        high_action_dim: h (the paper: 4).
        n_types: number of dynamics types (16).
        hidden: MLP hidden sizes.
        type_encoding: ``"onehot"`` (default) or ``"embedding"`` (a learnt ``embed_dim`` vector).
        in_keys: ``[action, dynamics_type]``; out_keys: ``[high_action]``.
    """

    def __init__(self, action_dim: int = 2, high_action_dim: int = 4, n_types: int = N_TYPES,
                 hidden: Sequence[int] = (128, 128), type_encoding: str = "onehot",
                 embed_dim: int = 8, in_keys=(ACTION, DYNAMICS_TYPE), out_keys=(HIGH_ACTION,)):
        super().__init__()
        self.in_keys, self.out_keys = list(in_keys), list(out_keys)
        self.action_dim, self.high_action_dim, self.n_types = action_dim, high_action_dim, n_types
        self.type_encoding = type_encoding
        if type_encoding == "onehot":
            type_dim = n_types
            self.embedding = None
        elif type_encoding == "embedding":
            type_dim = embed_dim
            self.embedding = nn.Embedding(n_types, embed_dim)
        else:
            raise ValueError(f"type_encoding must be onehot or embedding, got {type_encoding!r}")
        self.net = make_mlp(action_dim + type_dim, high_action_dim, hidden)

    def _type_features(self, types: torch.Tensor, params: dict | None = None) -> torch.Tensor:
        types = types.long()
        if self.embedding is None:
            return F.one_hot(types, self.n_types).float()
        w = self.embedding.weight if params is None else params["embedding.weight"]
        return F.embedding(types, w)

    def encode(self, action: torch.Tensor, types: torch.Tensor) -> torch.Tensor:
        x = torch.cat([action, self._type_features(types).to(action.dtype)], -1)
        return self.net(x)

    def encode_detached(self, action: torch.Tensor, types: torch.Tensor) -> torch.Tensor:
        """E_a with its parameters detached: gradients flow to the *action* (so a critic
        built on it still gives the actor a policy gradient) but never to E_a's weights."""
        params = {k: v.detach() for k, v in self.named_parameters()}
        feats = self._type_features(types, params).to(action.dtype)
        x = torch.cat([action, feats], -1)
        net_params = {k[len("net."):]: v for k, v in params.items() if k.startswith("net.")}
        return torch.func.functional_call(self.net, net_params, (x,))

    def forward(self, td):
        td.set(self.out_keys[0], self.encode(td.get(self.in_keys[0]), td.get(self.in_keys[1])))
        return td


class MeanHighLevelAction(TensorDictModuleBase):
    """Writes the mean high-level action of the neighbours (optionally attention-weighted).

    in_keys: ``[high_action, neighbour_mask]`` or, with ``weights_key``,
    ``[high_action, neighbour_mask, weights]``; out_keys: ``[mean_high_action]``.
    """

    def __init__(self, in_keys=(HIGH_ACTION, NEIGHBOUR_MASK), out_keys=(MEAN_HIGH_ACTION,),
                 weights_key=None, divide_by_count: bool = False):
        super().__init__()
        self.in_keys = list(in_keys) + ([weights_key] if weights_key is not None else [])
        self.out_keys = list(out_keys)
        self.weighted = weights_key is not None
        self.divide_by_count = divide_by_count

    def forward(self, td):
        values, mask = td.get(self.in_keys[0]), td.get(self.in_keys[1])
        weights = td.get(self.in_keys[2]) if self.weighted else None
        td.set(self.out_keys[0], mean_over_neighbours(values, weights, mask, self.divide_by_count))
        return td


class StateDecoder(TensorDictModuleBase):
    """D_s: (mean high-level action of the neighbours, own observation s_t) -> s_{t+1}.

    Output ``s_t + MLP(ma_i, s_t)`` (a residual: most of the observation barely moves in one
    step). ``own_action_dim > 0`` additionally feeds the own high-level action (not in the
    paper's Eq.; off by default).

    in_keys: ``[mean_high_action, observation]`` (+ ``high_action`` with ``own_action_dim``);
    out_keys: ``[next_observation_pred]``.
    """

    def __init__(self, obs_dim: int, high_action_dim: int = 4, hidden: Sequence[int] = (128, 128),
                 own_action_dim: int = 0, in_keys=(MEAN_HIGH_ACTION, OBS),
                 out_keys=(NEXT_OBS_PRED,)):
        super().__init__()
        self.in_keys = list(in_keys) + ([HIGH_ACTION] if own_action_dim else [])
        self.out_keys = list(out_keys)
        self.own_action_dim = own_action_dim
        self.net = make_mlp(high_action_dim + obs_dim + own_action_dim, obs_dim, hidden)

    def decode(self, mean_action: torch.Tensor, obs: torch.Tensor,
               own_action: torch.Tensor | None = None) -> torch.Tensor:
        parts = [mean_action, obs] + ([own_action] if self.own_action_dim else [])
        return obs + self.net(torch.cat(parts, -1))

    def forward(self, td):
        own = td.get(self.in_keys[2]) if self.own_action_dim else None
        td.set(self.out_keys[0], self.decode(td.get(self.in_keys[0]), td.get(self.in_keys[1]), own))
        return td


def n_kept(rate: float, n_candidates: int, min_keep: int = 1) -> int:
    """How many other agents the top-k attention keeps: ``floor(rate * (n-1))``, at least
    ``min_keep`` when ``rate > 0``, at most ``n - 1``; 0 when ``rate <= 0`` or no other agent."""
    if rate <= 0 or n_candidates <= 0:
        return 0
    k = math.floor(rate * n_candidates + 1e-9)
    return int(min(max(k, min_keep), n_candidates))


__all__ = [
    "ACTION", "DYNAMICS_TYPE", "HIGH_ACTION", "MEAN_HIGH_ACTION", "NEIGHBOUR_MASK",
    "NEXT_OBS_PRED", "OBS", "HighLevelActionEncoder", "MeanHighLevelAction", "Neighbourhood",
    "StateDecoder", "default_layout", "gather_others", "make_mlp", "mean_over_neighbours",
    "n_kept", "others_index", "types_from_obs",
]
