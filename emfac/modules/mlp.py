"""Per-agent, non-shared MLPs evaluated for all agents in one batched matmul.

``PerAgentMLP`` holds one weight stack per layer, of shape ``(n_agents, in, out)``, and
maps ``(*B, n_agents, in)`` to ``(*B, n_agents, out)`` with ``torch.baddbmm``: agent ``i``
only ever sees its own weights (``share_params=False`` semantics of TorchRL's
``MultiAgentMLP``), with no Python loop over agents and no inner ``vmap``. It is
``vmap``-compatible, so TorchRL's ``TD3Loss`` can stack twin critics around it.
On this CPU it is several times cheaper per call than ``MultiAgentMLP`` (see docs/trainer.md).
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from torch import nn

from emfac.precision import float32_under_autocast

ACTIVATIONS = {"relu": lambda: nn.ReLU(inplace=True), "tanh": nn.Tanh, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU}


class PerAgentLinear(nn.Module):
    """``n_stacks`` independent linear maps: weight ``(n_stacks, in, out)``, bias
    ``(n_stacks, 1, out)``; ``(n_stacks, M, in)`` -> ``(n_stacks, M, out)``.

    ``float32_output``: the layer stays float32 under autocast (a network's output layer,
    ``emfac.precision``)."""

    def __init__(self, n_agents: int, in_features: int, out_features: int,
                 float32_output: bool = False):
        super().__init__()
        self.n_agents, self.in_features, self.out_features = n_agents, in_features, out_features
        self.float32_output = bool(float32_output)
        self.weight = nn.Parameter(torch.empty(n_agents, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(n_agents, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self):
        # the nn.Linear default, drawn independently for every agent
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def orthogonal_(self, gain: float) -> None:
        """HARL's initialisation: orthogonal weights (per agent) with ``gain``, zero bias."""
        with torch.no_grad():
            for w in self.weight:
                nn.init.orthogonal_(w, gain=gain)
            self.bias.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (n, M, in) agent-major
        if self.float32_output:
            return float32_under_autocast(self._map, x)
        return self._map(x)

    def _map(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class PerAgentLayerNorm(nn.Module):
    """LayerNorm over the features with one affine pair per stack (HARL's feature
    normalisation on the network input); ``(n_stacks, M, d)``."""

    def __init__(self, n_agents: int, features: int):
        super().__init__()
        self.features = features
        self.weight = nn.Parameter(torch.ones(n_agents, 1, features))
        self.bias = nn.Parameter(torch.zeros(n_agents, 1, features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.layer_norm(x, (self.features,)) * self.weight + self.bias


class TypeOneHot(nn.Module):
    """Appends the one-hot of the dynamics type, read back from the input feature
    ``index`` (``type / (n_types - 1)``, the observation's encoding): ``(..., d)`` ->
    ``(..., d + n_types)``. A comparison, not ``one_hot``, so it runs under ``vmap`` and
    exports to ONNX. ``n_types``: the game's ``N_TYPES`` (16) by default."""

    def __init__(self, index: int, n_types: int | None = None):
        super().__init__()
        if n_types is None:
            # imported here: the game (and torchrl with it) loads only for a network that
            # reads its types, not with every MLP
            from perimeter_defense.dynamics import N_TYPES

            n_types = N_TYPES
        self.index, self.n_types = int(index), int(n_types)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # no buffer: the loss's parameter lists (and the per-agent optimiser) hold tensors only
        levels = torch.arange(self.n_types, dtype=x.dtype, device=x.device)
        t = x[..., self.index:self.index + 1] * (self.n_types - 1)
        return torch.cat([x, ((t - levels).abs() < 0.5).to(x.dtype)], -1)


class PerAgentMLP(nn.Module):
    """``(*B, n_agents, in)`` -> ``(*B, n_agents, out)``, one network per agent.

    Options (each a recipe key, docs/learning.md):
        share_params: one network for all agents (weight stacks of size 1, every agent's
            rows in one matmul); with ``agent_id`` the one-hot agent index is appended to
            the input so a shared network can still tell the agents apart.
        type_index: input feature holding ``type / 15``; its one-hot is appended.
        input_norm: LayerNorm over the input features (after the one-hots).
        init: ``default`` (nn.Linear's) or ``orthogonal`` (hidden gain sqrt(2), output gain
            ``out_gain``, zero biases: HARL).
    """

    def __init__(
        self,
        n_agents: int,
        in_features: int,
        out_features: int,
        hidden: Sequence[int] = (128, 128),
        activation: str = "relu",
        out_activation: str | None = None,
        share_params: bool = False,
        agent_id: bool = False,
        type_index: int | None = None,
        input_norm: bool = False,
        init: str = "default",
        out_gain: float = 1.0,
    ):
        super().__init__()
        self.n_agents = n_agents
        self.in_features = in_features
        self.out_features = out_features
        self.share_params = bool(share_params)
        self.agent_id = bool(agent_id and share_params and n_agents > 1)
        stacks = 1 if self.share_params else n_agents
        act = ACTIVATIONS[activation]
        front: list[nn.Module] = []
        width = in_features
        if type_index is not None:
            front.append(TypeOneHot(type_index))
            width += front[-1].n_types
        if self.agent_id:
            width += n_agents
        self.front = nn.Sequential(*front)
        dims = [width, *hidden, out_features]
        layers: list[nn.Module] = []
        if input_norm:
            layers.append(PerAgentLayerNorm(stacks, width))
        linears = []
        for i, (a, b) in enumerate(itertools.pairwise(dims)):
            linears.append(PerAgentLinear(stacks, a, b, float32_output=i == len(dims) - 2))
            layers.append(linears[-1])
            if i < len(dims) - 2:
                layers.append(act())
        if out_activation is not None:
            layers.append(ACTIVATIONS[out_activation]())
        self.net = nn.Sequential(*layers)
        if init == "orthogonal":
            for lin in linears[:-1]:
                lin.orthogonal_(math.sqrt(2))
            linears[-1].orthogonal_(out_gain)
        elif init != "default":
            raise ValueError(f"unknown algo.init {init!r}; known: default, orthogonal")

    def features(self, x: torch.Tensor, agent: int | None = None) -> torch.Tensor:
        """The network's input: ``x`` with the one-hots appended. ``x`` is ``(*B, n, in)``,
        or with ``agent=k`` agent k's rows alone, ``(*B, in)``."""
        x = self.front(x)
        if self.agent_id:
            eye = torch.eye(self.n_agents, dtype=x.dtype, device=x.device)
            ids = eye if agent is None else eye[agent]
            x = torch.cat([x, ids.expand(*x.shape[:-1], self.n_agents)], -1)
        return x

    def agent_forward(self, x: torch.Tensor, k: int) -> torch.Tensor:
        """Agent ``k``'s network alone on its rows ``x`` ``(*B, in)`` -> ``(*B, out)``: slice k
        of each weight stack (1/n of the work), or the shared network on agent k's rows."""
        batch = x.shape[:-1]
        h = self.features(x, agent=k)
        h = h.reshape(1, -1, h.shape[-1])
        if self.share_params:
            h = self.net(h)
            return h.reshape(*batch, h.shape[-1])
        for layer in self.net:
            if isinstance(layer, PerAgentLinear):
                h = torch.baddbmm(layer.bias[k:k + 1], h, layer.weight[k:k + 1])
            elif isinstance(layer, PerAgentLayerNorm):
                h = torch.nn.functional.layer_norm(h, (layer.features,)) \
                    * layer.weight[k:k + 1] + layer.bias[k:k + 1]
            else:
                h = layer(h)
        return h.reshape(*batch, h.shape[-1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = self.n_agents
        if x.shape[-2] != n:
            raise ValueError(f"expected {n} agents on dim -2, got shape {tuple(x.shape)}")
        batch = x.shape[:-2]
        x = self.features(x)
        if self.share_params:
            h = self.net(x.reshape(1, -1, x.shape[-1]))  # every agent's rows, one network
            return h.reshape(*batch, n, self.out_features)
        h = x.reshape(-1, n, x.shape[-1]).transpose(0, 1)  # (n, M, in)
        h = self.net(h)
        return h.transpose(0, 1).reshape(*batch, n, self.out_features)


class _Tail(nn.Module):
    def __init__(self, body: nn.Module, act: nn.Module):
        super().__init__()
        self.body, self.act = body, act

    def forward(self, x):
        return self.act(self.body(x))


def make_mlp(kind: str, n_agents: int, in_features: int, out_features: int,
             hidden: Sequence[int], activation: str = "relu",
             out_activation: str | None = None, **options) -> nn.Module:
    """``kind``: ``per_agent`` (PerAgentMLP, the default; ``options`` are its keyword
    options) or ``multiagent_mlp`` (TorchRL's ``MultiAgentMLP``, kept for comparison: same
    maths, slower here; of the options only ``share_params``)."""
    if kind == "per_agent":
        return PerAgentMLP(n_agents, in_features, out_features, hidden, activation,
                           out_activation, **options)
    if kind == "multiagent_mlp":
        from torchrl.modules import MultiAgentMLP

        if (options.get("agent_id") or options.get("type_index") is not None
                or options.get("input_norm") or options.get("init", "default") != "default"):
            raise ValueError("algo.mlp=multiagent_mlp supports none of type_input=onehot, "
                             "input_norm, init=orthogonal, nor a shared critic of the global "
                             "state (it would need the agent's index)")
        net = MultiAgentMLP(
            n_agent_inputs=in_features, n_agent_outputs=out_features, n_agents=n_agents,
            centralized=False, share_params=bool(options.get("share_params")), depth=len(hidden), num_cells=list(hidden),
            activation_class={"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}[activation],
        )
        return _Tail(net, ACTIVATIONS[out_activation]()) if out_activation else net
    raise KeyError(f"unknown algo.mlp {kind!r}; known: per_agent, multiagent_mlp")


def network_options(cfg, type_index: int | None, out_gain: float = 1.0,
                    agent_id: bool = False) -> dict:
    """The recipe's network options (``algo.share_params``, ``type_input``, ``input_norm``,
    ``init``) for one network whose input holds the type at ``type_index`` (None: nowhere).
    ``agent_id``: a shared network gets the agent index too (for an input that is the same
    for every agent, such as the global state and joint action)."""
    a = cfg.algo
    if a.type_input not in ("scalar", "onehot"):
        raise ValueError(f"algo.type_input must be scalar or onehot, got {a.type_input!r}")
    return {
        "share_params": bool(a.share_params), "agent_id": agent_id,
        "type_index": type_index if a.type_input == "onehot" else None,
        "input_norm": bool(a.input_norm), "init": a.init, "out_gain": out_gain,
    }


def obs_type_index(info: dict) -> int | None:
    """Where the observation holds ``type / 15`` (the ``self`` block's feature 8), or None
    for an environment without that layout."""
    layout = info.get("obs_layout")
    if layout is None or "self" not in layout:
        return None
    from emfac.modules.high_level_action import TYPE_INDEX

    return layout["self"].start + TYPE_INDEX
