"""Actors, critic-input builders and critics (TensorDictModules)."""
from emfac.modules.actors import mlp_actor
from emfac.modules.critic_inputs import (
    CRITIC_INPUT,
    AgentGlobalState,
    CriticInputBuilder,
    GlobalStateJointAction,
    GlobalStateJointObs,
    LocalObsAction,
)
from emfac.modules.critics import STATE_ACTION_VALUE, make_qvalue
from emfac.modules.mlp import PerAgentLinear, PerAgentMLP

__all__ = [
    "CRITIC_INPUT",
    "STATE_ACTION_VALUE",
    "AgentGlobalState",
    "CriticInputBuilder",
    "GlobalStateJointAction",
    "GlobalStateJointObs",
    "LocalObsAction",
    "PerAgentLinear",
    "PerAgentMLP",
    "make_qvalue",
    "mlp_actor",
]
