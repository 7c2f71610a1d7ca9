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

ACTIVATIONS = {"relu": lambda: nn.ReLU(inplace=True), "tanh": nn.Tanh, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU}


class PerAgentLinear(nn.Module):
    def __init__(self, n_agents: int, in_features: int, out_features: int):
        super().__init__()
        self.n_agents, self.in_features, self.out_features = n_agents, in_features, out_features
        self.weight = nn.Parameter(torch.empty(n_agents, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(n_agents, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self):
        # the nn.Linear default, drawn independently for every agent
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: (n, M, in) agent-major
        return torch.baddbmm(self.bias, x, self.weight)


class PerAgentMLP(nn.Module):
    def __init__(
        self,
        n_agents: int,
        in_features: int,
        out_features: int,
        hidden: Sequence[int] = (128, 128),
        activation: str = "relu",
        out_activation: str | None = None,
    ):
        super().__init__()
        self.n_agents = n_agents
        self.in_features = in_features
        self.out_features = out_features
        act = ACTIVATIONS[activation]
        dims = [in_features, *hidden, out_features]
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(itertools.pairwise(dims)):
            layers.append(PerAgentLinear(n_agents, a, b))
            if i < len(dims) - 2:
                layers.append(act())
        if out_activation is not None:
            layers.append(ACTIVATIONS[out_activation]())
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = self.n_agents
        if x.shape[-2] != n:
            raise ValueError(f"expected {n} agents on dim -2, got shape {tuple(x.shape)}")
        batch = x.shape[:-2]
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
             out_activation: str | None = None) -> nn.Module:
    """``kind``: ``per_agent`` (PerAgentMLP, the default) or ``multiagent_mlp`` (TorchRL's
    ``MultiAgentMLP(share_params=False)``, kept for comparison: same maths, slower here)."""
    if kind == "per_agent":
        return PerAgentMLP(n_agents, in_features, out_features, hidden, activation,
                           out_activation)
    if kind == "multiagent_mlp":
        from torchrl.modules import MultiAgentMLP

        net = MultiAgentMLP(
            n_agent_inputs=in_features, n_agent_outputs=out_features, n_agents=n_agents,
            centralized=False, share_params=False, depth=len(hidden), num_cells=list(hidden),
            activation_class={"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}[activation],
        )
        return _Tail(net, ACTIVATIONS[out_activation]()) if out_activation else net
    raise KeyError(f"unknown algo.mlp {kind!r}; known: per_agent, multiagent_mlp")
