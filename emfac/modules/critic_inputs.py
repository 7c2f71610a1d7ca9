"""Critic-input builders: TensorDictModules placed before the per-agent critic MLP.

Each builder reads the transition and writes ``("defenders", "critic_input")`` of shape
``(*B, n, out_dim)``; its ``out_dim`` sizes the critic. Recipes choose one by name
(``algo.critic_input``, the names in ``emfac.registry.CRITIC_INPUTS``); the mean-field and
EMFAC builders live in ``mean_field`` and ``emfac_critic_inputs``.

| name     | reads                                   | out_dim                 |
|----------|-----------------------------------------|-------------------------|
| `local`  | own observation, own action             | obs_dim + act_dim       |
| `global` | global ``"state"``, joint action        | state_dim + n * act_dim |
| `global_obs` | ``"state"``, every observation, joint action | state_dim + n * (obs_dim + act_dim) |
| `agent_global` | own obs and action, ``"state"``, the others' actions | obs_dim + state_dim + n * act_dim |
| `local_state` | own obs and action, ``"state"`` (an asymmetric critic) | obs_dim + act_dim + state_dim |
"""
from __future__ import annotations

from typing import ClassVar

import torch
from tensordict.nn import TensorDictModuleBase

from emfac.modules.high_level_action import gather_others

OBS = ("defenders", "observation")
ACTION = ("defenders", "action")
CRITIC_INPUT = ("defenders", "critic_input")


class CriticInputBuilder(TensorDictModuleBase):
    """Base class: subclasses set ``in_keys`` and ``out_dim`` and implement ``build(td)``."""

    out_keys: ClassVar[list] = [CRITIC_INPUT]
    out_dim: int
    obs_first: ClassVar[bool] = True
    """The output starts with the agent's own observation (or a reweighting of it that keeps
    the ``self`` block), so the observation's type feature sits at the same index."""
    uses_attention: bool = False
    """The input is weighted by EMFAC's f_att (its learner then trains f_att and caches the
    frozen top-k)."""
    same_for_every_agent: ClassVar[bool] = False
    """Every agent's row is ``[context(td), a_1..a_n]``: one team critic can read it, and a
    step that values one agent at a time builds that row once (``context``)."""

    def prepare(self, td) -> None:
        """Write into the sampled batch ``td`` what the critic step and the actor step of one
        update both read, before either runs (the learner calls it once per update); nothing
        by default."""

    def forward(self, td):
        td.set(CRITIC_INPUT, self.build(td))
        return td


class LocalObsAction(CriticInputBuilder):
    """Independent learners (IDDPG, ITD3): agent i's critic sees o_i and a_i."""

    def __init__(self, info: dict):
        super().__init__()
        self.in_keys = [OBS, ACTION]
        self.out_dim = info["obs_dim"] + info["action_dim"]

    def build(self, td):
        return torch.cat([td.get(OBS), td.get(ACTION)], -1)


class GlobalStateJointAction(CriticInputBuilder):
    """Centralised critics (MADDPG, MATD3): every agent's critic sees s and (a_1..a_n).

    The joint action is in agent index order and the same for every agent, so a shared
    critic network (``algo.share_params``) is given the agent index (``make_qvalue``). Row
    i's joint action passes gradient through agent i's own action only (MADDPG, Lowe et al. 2017:
    ``grad_{theta_i} J = E[grad_{theta_i} pi_i(o_i) grad_{a_i} Q_i(s, a_1..a_n)]``, the
    other agents' actions given).
    """

    obs_first: ClassVar[bool] = False
    same_for_every_agent: ClassVar[bool] = True

    def __init__(self, info: dict, own_action_gradient: bool = True):
        super().__init__()
        self.in_keys = ["state", ACTION]
        self.info, self.n = info, info["n_agents"]
        self.own_action_gradient = own_action_gradient  # False for one team critic (HARL)
        self.out_dim = info["state_dim"] + self.n * info["action_dim"]

    def for_team_critic(self) -> GlobalStateJointAction:
        """This input for HARL's one team critic, a new builder: every actor follows dQ/da_i
        of that one Q, so the actor step keeps the gradient of every slot of the joint action
        (MADDPG's per-critic masking is for one critic per agent)."""
        return type(self)(self.info, own_action_gradient=False)

    def context(self, td) -> torch.Tensor:
        """What every critic sees besides the joint action: ``(*B, out_dim - n * act_dim)``."""
        return td.get("state")

    def build(self, td):
        state = self.context(td)
        action = td.get(ACTION)
        n = self.n
        if self.own_action_gradient:
            # MADDPG's actor gradient: Q_i climbs dQ_i/da_i with the others' actions held
            # fixed. Row i carries the same values as the joint action, but only its own slot
            # keeps the graph, so actor j gets no gradient from Q_i (i != j). Summing all n
            # critics through one shared joint action would give actor i every critic's
            # gradient, (n - 1)/n of it from the other agents' critics. On actions without a
            # graph (the critic's step, the target) it is the joint action, value for value.
            eye = torch.eye(n, dtype=action.dtype, device=action.device).unsqueeze(-1)
            fixed = action.detach().unsqueeze(-3)  # (*B, 1, n, act)
            joint = (fixed + eye * (action.unsqueeze(-3) - fixed)).flatten(-2)  # (*B, n, n*act)
            s = state.unsqueeze(-2).expand(*state.shape[:-1], n, state.shape[-1])
            return torch.cat([s, joint], -1)
        joint = action.flatten(-2)  # (*B, n*act)
        x = torch.cat([state, joint], -1).unsqueeze(-2)
        return x.expand(*x.shape[:-2], n, x.shape[-1])


class GlobalStateJointObs(GlobalStateJointAction):
    """``global`` with every agent's observation beside the state: ``[s, o_1..o_n, a_1..a_n]``,
    the same for every agent, so a team critic (HADDPG, HATD3) can use it. The observations
    hold each target's bearing in the defender's own frame, which the world-frame state leaves
    the critic to work out (HARL's environment state for MPE is the joint observation).
    """

    def __init__(self, info: dict, own_action_gradient: bool = True):
        super().__init__(info, own_action_gradient)
        self.in_keys = ["state", OBS, ACTION]
        self.out_dim += self.n * info["obs_dim"]

    def context(self, td) -> torch.Tensor:
        return torch.cat([td.get("state"), td.get(OBS).flatten(-2)], -1)


class AgentGlobalState(CriticInputBuilder):
    """Centralised critics seen from agent i: ``[o_i, a_i, s, a_{-i}]``.

    The global state of ``global`` holds world coordinates and headings, from which a critic
    must work out where agent i's target lies in agent i's own frame; the own observation
    carries that directly (HARL's agent-specific "FP" state, MAPPO's agent-specific global
    state). The own action comes first and the others' follow in index order without agent i,
    so one shared critic needs no agent id to find its own slot. When the actions carry
    gradient (the actor step), the others' actions are detached: MADDPG's
    ``grad_{a_i} Q_i(x, a_1..a_n)`` with the other agents' actions given.
    Shape: ``(*B, n, obs_dim + act_dim + state_dim + (n - 1) act_dim)``.
    """

    def __init__(self, info: dict):
        super().__init__()
        self.in_keys = [OBS, "state", ACTION]
        self.n = info["n_agents"]
        self.out_dim = info["obs_dim"] + info["state_dim"] + self.n * info["action_dim"]

    def build(self, td):
        obs, state, action = td.get(OBS), td.get("state"), td.get(ACTION)
        n = self.n
        # (*B, n, (n-1) act), j != i in index order; given, so the actor step climbs
        # dQ_i/da_i alone
        rest = gather_others(action.detach(), n).flatten(-2)
        s = state.unsqueeze(-2).expand(*state.shape[:-1], n, state.shape[-1])
        return torch.cat([obs, action, s, rest], -1)


class LocalObsActionState(CriticInputBuilder):
    """An independent learner's asymmetric critic: ``[o_i, a_i, s]``.

    The actor still reads only o_i; the critic also reads the simulator's ``"state"`` (every
    defender's and attacker's position and velocity), which training may use and deployment
    never needs (centralised training, decentralised execution). No other agent's action
    enters, so the learner stays independent. Shape: ``(*B, n, obs_dim + act_dim +
    state_dim)``.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> b = LocalObsActionState({"obs_dim": 4, "action_dim": 2, "state_dim": 6, "n_agents": 3})
    >>> td = TensorDict({OBS: torch.zeros(5, 3, 4), ACTION: torch.zeros(5, 3, 2),
    ...                  "state": torch.ones(5, 6)}, batch_size=[5])
    >>> b(td).get(CRITIC_INPUT).shape, b.out_dim
    (torch.Size([5, 3, 12]), 12)
    """

    def __init__(self, info: dict):
        super().__init__()
        self.in_keys = [OBS, ACTION, "state"]
        self.out_dim = info["obs_dim"] + info["action_dim"] + info["state_dim"]

    def build(self, td):
        obs, state = td.get(OBS), td.get("state")
        s = state.unsqueeze(-2).expand(*obs.shape[:-1], state.shape[-1])
        return torch.cat([obs, td.get(ACTION), s], -1)


# the CRITIC_INPUTS factories (emfac.registry): (info, cfg) -> builder
def local_obs_action(info: dict, cfg=None) -> LocalObsAction:
    return LocalObsAction(info)


def global_state_joint_action(info: dict, cfg=None) -> GlobalStateJointAction:
    return GlobalStateJointAction(info)


def global_state_joint_obs(info: dict, cfg=None) -> GlobalStateJointObs:
    return GlobalStateJointObs(info)


def agent_global_state(info: dict, cfg=None) -> AgentGlobalState:
    return AgentGlobalState(info)


def local_obs_action_state(info: dict, cfg=None) -> LocalObsActionState:
    return LocalObsActionState(info)
