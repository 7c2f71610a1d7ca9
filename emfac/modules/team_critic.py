"""HARL's one team critic for HATD3 / HADDPG (``algo.loss: td3_team`` / ``ddpg_team``, the
paper's setting): one critic MLP on the input that is the same for every agent, Q(s, a_1..a_n).
Its losses, on the mean defender reward, are ``emfac.losses.team``.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from emfac.errors import RecipeError
from emfac.modules.critic_inputs import CRITIC_INPUT
from emfac.modules.mlp import ACTIVATIONS

TEAM_VALUE = "team_state_action_value"


class TeamHead(nn.Module):
    """One critic MLP on the (agent-independent) critic input: ``(*B, n, D)`` -> ``(*B, 1)``.

    The recipe's critic-input builder (``global``: global state and joint action) writes the
    same row for every agent; the team critic reads row 0 once. The recipe's network options
    apply as to the per-agent critics: ``input_norm`` (a LayerNorm on the input) and
    ``init=orthogonal`` (hidden gain sqrt 2, output gain 1, zero biases). ``type_input`` adds
    nothing here, as for every critic on the global state: the state holds each defender's
    type and no single own type exists to one-hot.
    """

    def __init__(self, in_dim: int, hidden, activation: str = "relu", input_norm: bool = False,
                 init: str = "default"):
        super().__init__()
        self.input_norm = bool(input_norm)
        dims = [in_dim, *hidden, 1]
        layers: list[nn.Module] = [nn.LayerNorm(in_dim)] if input_norm else []
        linears = []
        for i in range(len(dims) - 1):
            linears.append(nn.Linear(dims[i], dims[i + 1]))
            layers.append(linears[-1])
            if i < len(dims) - 2:
                layers.append(nn.ReLU() if activation == "relu" else ACTIVATIONS[activation]())
        self.net = nn.Sequential(*layers)
        if init == "orthogonal":
            for k, lin in enumerate(linears):
                nn.init.orthogonal_(lin.weight, gain=math.sqrt(2) if k < len(linears) - 1 else 1.0)
                nn.init.zeros_(lin.bias)
        elif init != "default":
            raise ValueError(f"unknown algo.init {init!r}; known: default, orthogonal")

    def forward(self, x):
        return self.net(x[..., 0, :])

    def agent_forward(self, x: torch.Tensor, k: int) -> torch.Tensor:
        """The value of the one row ``x`` ``(*B, D)`` -> ``(*B, 1)``, the same for every
        agent ``k``."""
        return self.net(x)

    def first_layer(self) -> tuple[nn.Linear, nn.Module] | None:
        """The first linear layer and the rest of the network, for a caller that computes the
        first layer's parts separately; None when a LayerNorm comes first."""
        return None if self.input_norm else (self.net[0], self.net[1:])


def team_qvalue(qvalue, cfg):
    """HARL's single centralised critic, built around the recipe's critic-input builder."""
    from tensordict.nn import TensorDictModule, TensorDictSequential

    builder = qvalue[0]
    if not builder.same_for_every_agent:
        raise RecipeError(f"recipe {cfg.recipe!r}: a team critic needs critic_input: global or "
                          f"global_obs (the same input for every agent), got "
                          f"{cfg.algo.critic_input!r}")
    builder = builder.for_team_critic()
    head = TeamHead(builder.out_dim, list(cfg.algo.hidden), cfg.algo.activation,
                    input_norm=bool(cfg.algo.input_norm), init=cfg.algo.init)
    return TensorDictSequential(builder, TensorDictModule(head, [CRITIC_INPUT], [TEAM_VALUE]))


__all__ = ["TEAM_VALUE", "TeamHead", "team_qvalue"]
