"""HARL's one team critic for HATD3 / HADDPG (``algo.loss: td3_team`` / ``ddpg_team``, the
paper's setting): Q(s, a_1..a_n) on the mean defender reward, one critic for the team.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from emfac.errors import RecipeError
from emfac.modules.critic_inputs import ACTION, CRITIC_INPUT
from emfac.modules.mlp import ACTIVATIONS

# -- HARL's one team critic -----------------------------------------------------------------
TEAM_VALUE = "team_state_action_value"
TEAM_REWARD, TEAM_DONE, TEAM_TERMINATED = "team_reward", "team_done", "team_terminated"
TEAM_KEYS = {"state_action_value": TEAM_VALUE, "reward": TEAM_REWARD, "done": TEAM_DONE,
             "terminated": TEAM_TERMINATED}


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


def add_team_targets(td):
    """The team transition, as HARL's shared reward: r = mean_i r_i, done / terminated when
    every defender is (a spent defender gets reward 0, so the mean counts it as 0)."""
    nxt = td.get("next")
    nxt.set(TEAM_REWARD, nxt.get(("defenders", "reward")).mean(-2))
    nxt.set(TEAM_DONE, nxt.get(("defenders", "done")).all(-2))
    nxt.set(TEAM_TERMINATED, nxt.get(("defenders", "terminated")).all(-2))
    return td


def _team_offpolicy(loss, value_loss, actor_loss, critic_name, cfg):
    from emfac.losses import offpolicy

    return offpolicy(loss, lambda td: value_loss(add_team_targets(td)), actor_loss, critic_name,
                     TEAM_KEYS, cfg, per_agent=False)


def td3_team_loss(actor, qvalue, action_spec, cfg):
    """TD3 with HARL's one team critic (twin): Q(s, a_1..a_n) on the mean defender reward.
    Of the per-agent critic the trainer built (``qvalue``) only the input builder is used."""
    from emfac.losses import TwinCriticTD3Loss, with_critic_context

    a, q = cfg.algo, team_qvalue(qvalue, cfg)
    loss = TwinCriticTD3Loss(
        with_critic_context(actor, q), q, action_spec=action_spec,
        num_qvalue_nets=a.num_qvalue_nets, policy_noise=a.policy_noise,
        noise_clip=a.noise_clip, loss_function=a.loss_function,
        deactivate_vmap=not a.vmap_critics,
    )
    loss.set_keys(action=ACTION)
    return _team_offpolicy(loss, loss.value_loss, loss.actor_loss, "qvalue_network_params", cfg)


def ddpg_team_loss(actor, qvalue, action_spec, cfg):
    """DDPG with HARL's one team critic (see ``td3_team``)."""
    from torchrl.objectives import DDPGLoss

    from emfac.losses import with_critic_context

    q = team_qvalue(qvalue, cfg)
    loss = DDPGLoss(with_critic_context(actor, q), q, loss_function=cfg.algo.loss_function,
                    delay_actor=True)
    return _team_offpolicy(loss, loss.loss_value, loss.loss_actor, "value_network_params", cfg)


__all__ = ["TEAM_KEYS", "TeamHead", "add_team_targets", "ddpg_team_loss", "td3_team_loss",
           "team_qvalue"]
