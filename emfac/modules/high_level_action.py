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

The neighbourhood (:class:`Neighbourhood`, in ``neighbourhood.py`` with the keys and the
layout, importable from here too) says where the other agents' blocks sit in the
observation and who counts as a neighbour. Its defaults are this game's: blocks of 3 features
with the distance first, "all other live defenders" (a done defender shows at ``far_distance``,
5.0, the environment's ``obs_far_distance``, and is never a neighbour), optionally only those
within ``radius``. Other layouts and neighbour rules (a distance computed from the block, a
mask the environment provides, no mask) are arguments; see docs/plugins.md and docs/emfac.md.

Keys: every module reads and writes ``(group, name)`` keys; :class:`GroupKeys` derives them
all from one group name (``"defenders"`` by default, e.g. ``"agents"`` for VMAS).
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from perimeter_defense.dynamics import N_TYPES
from tensordict.nn import TensorDictModuleBase
from torch import nn

from emfac.modules.neighbourhood import (
    ACTION,
    DEFAULT_GROUP,
    DYNAMICS_TYPE,
    FAR_DISTANCE,
    HIGH_ACTION,
    MEAN_HIGH_ACTION,
    NEIGHBOUR_MASK,
    NEXT_OBS_PRED,
    OBS,
    OTHER_DIM,
    SELF_DIM,
    TYPE_INDEX,
    BlockNorm,
    GroupKeys,
    Neighbourhood,
    default_layout,
    env_far_distance,
    gather_others,
    mean_over_neighbours,
    others_index,
    types_from_obs,
)
from emfac.precision import Float32Output


def make_mlp(in_dim: int, out_dim: int, hidden: Sequence[int] = (128, 128),
             activation: type = nn.ReLU) -> nn.Sequential:
    dims = [in_dim, *hidden, out_dim]
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(dims)):
        # the output layer stays float32 under autocast (emfac.precision)
        layers.append(Float32Output(a, b) if i == len(dims) - 2 else nn.Linear(a, b))
        if i < len(dims) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class HighLevelActionEncoder(TensorDictModuleBase):
    """E_a: (raw action, dynamics type) -> high-level action, one network for all agents.

    Args:
        action_dim: raw action size (2).
        high_action_dim: h (the paper: 4).
        n_types: number of dynamics types (the game's ``N_TYPES``, 16).
        hidden: MLP hidden sizes.
        type_encoding: ``"onehot"`` (default) or ``"embedding"`` (a learnt ``embed_dim`` vector).
        in_keys: ``[action, dynamics_type]``; out_keys: ``[high_action]``; by default under
            ``group`` (:class:`GroupKeys`).

    >>> from tensordict import TensorDict
    >>> enc = HighLevelActionEncoder(action_dim=2, high_action_dim=4, hidden=(32,))
    >>> td = TensorDict({("defenders", "action"): torch.rand(8, 5, 2) * 2 - 1,
    ...                  ("defenders", "dynamics_type"): torch.randint(0, N_TYPES, (8, 5))}, [8])
    >>> enc(td)["defenders", "high_action"].shape
    torch.Size([8, 5, 4])
    """

    def __init__(self, action_dim: int = 2, high_action_dim: int = 4, n_types: int = N_TYPES,
                 hidden: Sequence[int] = (128, 128), type_encoding: str = "onehot",
                 embed_dim: int = 8, in_keys=None, out_keys=None, group: str = DEFAULT_GROUP):
        super().__init__()
        k = GroupKeys(group)
        self.in_keys = list(in_keys or (k.action, k.dynamics_type))
        self.out_keys = list(out_keys or (k.high_action,))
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
            # a comparison, not F.one_hot, which reads the types' range back to the host
            levels = torch.arange(self.n_types, device=types.device)
            return (types.unsqueeze(-1) == levels).float()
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

    in_keys: ``[high_action, neighbour_mask]`` or, with ``weights_key`` (e.g.
    ``GroupKeys(group).attention_weights``), ``[high_action, neighbour_mask, weights]``;
    out_keys: ``[mean_high_action]``; by default under ``group`` (:class:`GroupKeys`).
    """

    def __init__(self, in_keys=None, out_keys=None, weights_key=None,
                 divide_by_count: bool = False, group: str = DEFAULT_GROUP):
        super().__init__()
        k = GroupKeys(group)
        in_keys = list(in_keys or (k.high_action, k.neighbour_mask))
        self.in_keys = in_keys + ([weights_key] if weights_key is not None else [])
        self.out_keys = list(out_keys or (k.mean_high_action,))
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
    out_keys: ``[next_observation_pred]``; by default under ``group`` (:class:`GroupKeys`).
    """

    def __init__(self, obs_dim: int, high_action_dim: int = 4, hidden: Sequence[int] = (128, 128),
                 own_action_dim: int = 0, in_keys=None, out_keys=None,
                 group: str = DEFAULT_GROUP):
        super().__init__()
        k = GroupKeys(group)
        in_keys = list(in_keys or (k.mean_high_action, k.observation))
        self.in_keys = in_keys + ([k.high_action] if own_action_dim else [])
        self.out_keys = list(out_keys or (k.next_observation_pred,))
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
    "ACTION", "DEFAULT_GROUP", "DYNAMICS_TYPE", "FAR_DISTANCE", "HIGH_ACTION", "MEAN_HIGH_ACTION",
    "NEIGHBOUR_MASK", "NEXT_OBS_PRED", "N_TYPES", "OBS", "OTHER_DIM", "SELF_DIM", "TYPE_INDEX",
    "BlockNorm", "GroupKeys",
    "HighLevelActionEncoder", "MeanHighLevelAction", "Neighbourhood", "StateDecoder",
    "default_layout", "env_far_distance", "gather_others",
    "make_mlp", "mean_over_neighbours", "n_kept", "others_index", "types_from_obs",
]
