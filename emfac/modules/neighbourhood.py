"""What every EMFAC module shares: the tensordict keys (:class:`GroupKeys`), this game's
observation layout, and the neighbourhood (:class:`Neighbourhood`: where the other agents'
blocks sit in the observation and who counts as a neighbour), with ``mean_over_neighbours``.
``emfac.modules.high_level_action`` re-exports all of it.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from perimeter_defense.config import GameConfig
from perimeter_defense.dynamics import N_TYPES

DEFAULT_GROUP = "defenders"  # this game's agent group


@dataclass(frozen=True)
class GroupKeys:
    """The tensordict keys EMFAC's modules read and write, all ``(group, name)``.

    One group name sets every default key: ``GroupKeys("agents").observation`` is
    ``("agents", "observation")``. The modules take ``group=`` and derive their default
    ``in_keys``/``out_keys`` from it; explicit ``in_keys``/``out_keys`` still win.
    """

    group: str = DEFAULT_GROUP

    def key(self, name: str) -> tuple[str, str]:
        return (self.group, name)

    # environment keys
    observation = property(lambda self: self.key("observation"))
    action = property(lambda self: self.key("action"))
    dynamics_type = property(lambda self: self.key("dynamics_type"))
    # written by the modules
    high_action = property(lambda self: self.key("high_action"))
    mean_high_action = property(lambda self: self.key("mean_high_action"))
    next_observation_pred = property(lambda self: self.key("next_observation_pred"))
    neighbour_mask = property(lambda self: self.key("neighbour_mask"))
    attention_scores = property(lambda self: self.key("attention_scores"))
    attention_weights = property(lambda self: self.key("attention_weights"))
    attended_observation = property(lambda self: self.key("attended_observation"))
    reward_pred = property(lambda self: self.key("reward_pred"))


_KEYS = GroupKeys(DEFAULT_GROUP)
OBS = _KEYS.observation
ACTION = _KEYS.action
DYNAMICS_TYPE = _KEYS.dynamics_type
HIGH_ACTION = _KEYS.high_action
MEAN_HIGH_ACTION = _KEYS.mean_high_action
NEXT_OBS_PRED = _KEYS.next_observation_pred
NEIGHBOUR_MASK = _KEYS.neighbour_mask

SELF_DIM = 9
OTHER_DIM = 3  # this game's other-agent block: distance, relative pitch, relative yaw
TYPE_INDEX = 8  # own type / 15 in the self block
FAR_DISTANCE = GameConfig.obs_far_distance  # the distance of a gone defender's block


def env_far_distance(info: dict) -> float:
    """The distance at which ``info["env"]`` shows a gone agent (its ``cfg.obs_far_distance``),
    the game's default where the info has no such environment."""
    env = info.get("env")
    return float(getattr(getattr(env, "cfg", None), "obs_far_distance", FAR_DISTANCE))


def default_layout(n: int) -> dict:
    """The environment's default observation layout for ``n`` defenders."""
    o = SELF_DIM + OTHER_DIM * (n - 1)
    return {"self": slice(0, SELF_DIM), "others": slice(SELF_DIM, o),
            "target": slice(o, o + 3)}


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
    start = layout["self"].start if layout is not None and "self" in layout else 0
    t = torch.round(obs[..., start + TYPE_INDEX] * (n_types - 1)).long()
    return t.clamp(0, n_types - 1)


class BlockNorm:
    """A distance read from an other-agent block: the Euclidean norm of its features
    ``[start:stop]`` (e.g. a relative position), ``(*B, n, n-1, w)`` -> ``(*B, n, n-1)``,
    in the block's units. A class rather than a lambda so that it pickles and prints."""

    def __init__(self, start: int = 0, stop: int | None = None):
        self.start, self.stop = int(start), None if stop is None else int(stop)

    def __call__(self, blocks: torch.Tensor) -> torch.Tensor:
        return torch.linalg.vector_norm(blocks[..., self.start:self.stop], dim=-1)

    def __repr__(self) -> str:
        return f"BlockNorm({self.start}, {self.stop})"


def _others_slice(layout, n_blocks: int, width: int) -> tuple[dict, slice]:
    """Normalise the ways of saying where the others' blocks sit to ``(layout dict, slice)``."""
    if isinstance(layout, bool):
        raise TypeError("layout must be None, a dict with an 'others' slice, an int or a slice")
    if isinstance(layout, int):  # the first feature of the first block
        sl = slice(layout, layout + width * n_blocks)
        return {"others": sl}, sl
    if isinstance(layout, slice):
        return {"others": layout}, layout
    if isinstance(layout, dict) and isinstance(layout.get("others"), slice):
        return dict(layout), layout["others"]
    raise TypeError("layout must be None, a dict with an 'others' slice, an int or a slice, "
                    f"got {layout!r}")


class Neighbourhood:
    """Where the other agents sit in the observation, and who counts as a neighbour.

    Agent i's observation ``(*B, n, o)`` holds ``n - 1`` contiguous blocks of ``other_dim``
    features, one per other agent, block ``k`` being agent ``k + (k >= i)`` (the others in the
    environment's agent order, self skipped). Everything outside the blocks is the agent's own
    part (:meth:`own`).

    Args:
        n_agents: n.
        layout: where the blocks sit. ``None``: this game's :func:`default_layout`; a dict
            with an ``"others"`` slice (``env.obs_layout``; its other entries are kept for
            whoever reads them); an int ``s``: the blocks start at feature ``s``; a slice:
            the blocks' features. The slice must hold exactly ``n - 1`` blocks.
        other_dim: w, the features in one block (this game: 3).
        distance: who is a neighbour, from the blocks. An int: the feature inside the block
            that is the distance (this game: 0); a callable ``(*B, n, n-1, w) ->
            (*B, n, n-1)`` (e.g. :class:`BlockNorm` for a relative-position block);
            ``None``: every other agent is a neighbour (no mask).
        radius: with a distance, only agents at distance ``<= radius`` are neighbours;
            ``None`` (default): no limit.
        far_distance: with a distance, the value the environment writes for an absent agent
            (this game's ``obs_far_distance``, 5.0: a done defender); agents at or beyond it
            are never neighbours. ``None``: no such marker.
        mask_key: read the mask from the tensordict under this key instead of computing it:
            bool ``(*B, n, n-1)`` in the blocks' order, or ``(*B, n, n)`` indexed by agent
            (the diagonal is dropped). ``distance``, ``radius`` and ``far_distance`` are
            then unused.
        group: the agent group whose keys the attention modules use by default
            (:class:`GroupKeys`).

    ``mode`` is ``"distance"``, ``"mask_key"`` or ``"all"``.

    Three defenders in this game's layout (self 9, two blocks of 3, target 3): agent 0's
    second other is at the far distance (gone), so it is not a neighbour:

    >>> nb = Neighbourhood(3)
    >>> obs = torch.zeros(4, 3, 18)
    >>> obs[..., 9], obs[..., 12] = 1.0, FAR_DISTANCE  # the distances of the two blocks
    >>> nb.blocks(obs).shape, nb.own(obs).shape
    (torch.Size([4, 3, 2, 3]), torch.Size([4, 3, 12]))
    >>> nb.mask(obs).shape, nb.mask(obs)[0, 0].tolist()
    (torch.Size([4, 3, 2]), [True, False])
    """

    def __init__(self, n_agents: int, layout=None, other_dim: int = OTHER_DIM, *,
                 distance: int | Callable[[torch.Tensor], torch.Tensor] | None = 0,
                 radius: float | None = None, far_distance: float | None = FAR_DISTANCE,
                 mask_key=None, group: str = DEFAULT_GROUP):
        if isinstance(other_dim, bool) or not isinstance(other_dim, int) or other_dim < 1:
            raise TypeError(f"other_dim must be a positive int, got {other_dim!r}")
        self.n = int(n_agents)
        self.other_dim = other_dim
        if layout is None:
            layout = default_layout(self.n)
        self.layout, sl = _others_slice(layout, self.n - 1, other_dim)
        if sl.stop - sl.start != other_dim * (self.n - 1) or sl.step not in (None, 1):
            raise ValueError(f"others slice {sl} does not hold {self.n - 1} blocks of {other_dim}")
        if isinstance(distance, int) and not isinstance(distance, bool):
            if not 0 <= distance < other_dim:
                raise ValueError(f"distance index {distance} is outside a block of {other_dim}")
        elif distance is not None and not callable(distance):
            raise TypeError(f"distance must be an int, a callable or None, got {distance!r}")
        if mask_key is not None and radius is not None:
            raise ValueError("radius applies to a distance; with mask_key the mask is read as is")
        self.distance = distance
        self.radius = None if radius is None else float(radius)
        self.far_distance = None if far_distance is None else float(far_distance)
        self.mask_key = mask_key
        self.keys = GroupKeys(group)

    @property
    def group(self) -> str:
        return self.keys.group

    @property
    def mode(self) -> str:
        if self.mask_key is not None:
            return "mask_key"
        return "all" if self.distance is None else "distance"

    @property
    def others(self) -> slice:
        return self.layout["others"]

    def blocks(self, obs: torch.Tensor) -> torch.Tensor:
        """``(*B, n, o)`` -> ``(*B, n, n-1, w)``: the other agents' blocks (a view)."""
        return obs[..., self.others].unflatten(-1, (self.n - 1, self.other_dim))

    def own(self, obs: torch.Tensor) -> torch.Tensor:
        """Everything that is not about another agent (self, target, extras): ``(*B, n, o - w(n-1))``."""
        sl = self.others
        return torch.cat([obs[..., :sl.start], obs[..., sl.stop:]], -1)

    def distances(self, obs: torch.Tensor) -> torch.Tensor:
        """``(*B, n, n-1)``: each other agent's distance, in the block's units."""
        blocks = self.blocks(obs)
        if callable(self.distance):
            return self.distance(blocks)
        if self.distance is None:
            raise ValueError("this neighbourhood has no distance (distance=None)")
        return blocks[..., self.distance]

    def mask(self, obs: torch.Tensor, td=None) -> torch.Tensor:
        """``(*B, n, n-1)`` bool: other agent k is a neighbour of agent i.

        ``td``: the tensordict to read ``mask_key`` from (needed only in that mode).
        """
        if self.mask_key is not None:
            if td is None:
                raise ValueError(f"the neighbour mask is read from {self.mask_key!r}: pass td")
            return self.from_agent_mask(td.get(self.mask_key))
        if self.distance is None:
            return torch.ones(obs.shape[:-1] + (self.n - 1,), dtype=torch.bool,
                              device=obs.device)
        d = self.distances(obs)
        m = torch.ones_like(d, dtype=torch.bool)
        if self.far_distance is not None:
            m = d < self.far_distance - 1e-6
        if self.radius is not None:
            m = m & (d <= self.radius)
        return m

    def from_agent_mask(self, mask: torch.Tensor) -> torch.Tensor:
        """A mask ``(*B, n, n-1)`` in the blocks' order, or ``(*B, n, n)`` by agent (turned
        into the former), as bool ``(*B, n, n-1)``."""
        mask = mask.bool()
        if mask.shape[-1] == self.n:
            mask = mask.gather(-1, others_index(self.n, mask.device).expand(*mask.shape[:-1], -1))
        if mask.shape[-2:] != (self.n, self.n - 1):
            raise ValueError(f"a neighbour mask must be (*B, {self.n}, {self.n - 1}) or "
                             f"(*B, {self.n}, {self.n}), got {tuple(mask.shape)}")
        return mask

    def weight_observation(self, obs: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """s_hat = (s_other, s_agent * w): the others' blocks scaled by ``weights``
        ``(*B, n, n-1)``, every other entry unchanged."""
        sl = self.others
        w = (self.blocks(obs) * weights.unsqueeze(-1)).flatten(-2)
        return torch.cat([obs[..., :sl.start], w, obs[..., sl.stop:]], -1)

    def __repr__(self) -> str:
        how = {"distance": f"distance={self.distance!r}, radius={self.radius}, "
                           f"far_distance={self.far_distance}",
               "mask_key": f"mask_key={self.mask_key!r}", "all": "distance=None"}[self.mode]
        return (f"Neighbourhood(n_agents={self.n}, others={self.others}, "
                f"other_dim={self.other_dim}, {how}, group={self.group!r})")


def mixing_matrix(row: torch.Tensor) -> torch.Tensor:
    """``(*B, n, n-1)`` weights in the others' block order -> ``(*B, n, n)`` by agent, 0 on
    the diagonal: ``mixing_matrix(w) @ v`` is ``sum_k w_ik v_{others(i, k)}``."""
    n = row.shape[-2]
    mix = row.new_zeros(*row.shape[:-1], n)
    return mix.scatter_(-1, others_index(n, row.device).expand(*row.shape), row)


def mean_over_neighbours(values: torch.Tensor, weights: torch.Tensor | None = None,
                         mask: torch.Tensor | None = None,
                         divide_by_count: bool = False, by_matrix: bool = False) -> torch.Tensor:
    """Mean of the neighbours' rows, ``(*B, n, h)`` -> ``(*B, n, h)``, no loop over agents.

    * ``weights is None``: the plain mean (1/N_i) sum_{j in N(i)} v_j over the neighbours
      (``mask``; all others when ``mask`` is None); zero when agent i has no neighbour.
    * ``weights`` ``(*B, n, n-1)`` (e.g. the top-k softmax weights, which sum to 1 over the
      kept agents): sum_j w_ij v_j, already a weighted mean. ``divide_by_count=True`` also
      divides by N_i (the paper's Eq. for the attention-weighted mean read literally).

    ``by_matrix``: the same sums as one product with :func:`mixing_matrix` of the weights (in
    another order: equal to float rounding), cheaper at large n.
    """
    n = values.shape[-2]
    if by_matrix:  # one (n, n) product per sample instead of (n, n-1, h) gathered rows
        if mask is None:
            mask = torch.ones(*values.shape[:-1], n - 1, dtype=torch.bool,
                              device=values.device)
        count = mask.sum(-1, keepdim=True).clamp(min=1).to(values.dtype)
        if weights is None:
            row = mask.to(values.dtype) / count
        else:
            row = weights / count if divide_by_count else weights
        return mixing_matrix(row.to(values.dtype)) @ values
    others = gather_others(values, n)  # (*B, n, n-1, h)
    if mask is None:
        mask = torch.ones(others.shape[:-1], dtype=torch.bool, device=values.device)
    count = mask.sum(-1, keepdim=True).clamp(min=1).to(values.dtype)
    if weights is None:
        return (others * mask.unsqueeze(-1).to(values.dtype)).sum(-2) / count
    out = (others * weights.unsqueeze(-1)).sum(-2)
    return out / count if divide_by_count else out
