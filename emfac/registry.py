"""Name -> factory tables: every part a recipe can choose by name, listed in this one file.

A recipe names its parts (``algo.name``'s learner, ``algo.actor``, ``algo.critic_input``,
``algo.loss``); the trainer and the learners look them up here and have no
``if algo == ...`` branch. Each entry is written ``"module:attribute"`` and imported on first
use, so the tables hold every built-in part without importing torch, and no module registers
itself as a side effect of being imported.

Your own part (a critic input for another environment, a new loss) joins with one line,
before the trainer is built::

    from emfac.registry import CRITIC_INPUTS
    CRITIC_INPUTS.register("my_input")(lambda info, cfg: MyCriticInput(info))

The factories' signatures, per table:

- ``ACTORS``: ``(info, cfg) -> TensorDictModule`` writing ``("defenders", "action")``.
- ``CRITIC_INPUTS``: ``(info, cfg) -> CriticInputBuilder`` (docs/trainer.md, *Modules*).
- ``LOSSES``: ``(actor, qvalue, action_spec, cfg) -> emfac.losses.OffPolicyLoss``.
- ``LEARNERS``: ``(info, cfg, actor) -> emfac.learners.base.Learner``, by ``algo.name``.

A learner reads the options of its own update (``algo.actor_update`` of HATD3 / HADDPG,
``algo.aux_losses`` of EMFAC) and refuses values it does not have.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Mapping


class Registry(Mapping):
    """A read-only name -> factory mapping whose built-in entries are imported lazily.

    ``entries`` maps a name to ``"package.module:attribute"``; ``register`` adds a factory
    object under a new name.
    """

    def __init__(self, kind: str, entries: Mapping[str, str] = ()):
        self.kind = kind
        self._entries: dict[str, str | Callable] = dict(entries)

    def register(self, name: str) -> Callable:
        def deco(fn):
            if name in self._entries:
                raise KeyError(f"{self.kind} {name!r} registered twice")
            self._entries[name] = fn
            return fn

        return deco

    def __getitem__(self, name: str):
        entry = self._entries[name]
        if isinstance(entry, str):
            module, attr = entry.split(":")
            entry = self._entries[name] = getattr(importlib.import_module(module), attr)
        return entry

    def __contains__(self, name) -> bool:  # without importing (Mapping's would)
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def get_or_raise(self, name: str):
        if name not in self._entries:
            raise KeyError(f"unknown {self.kind} {name!r}; known: {', '.join(sorted(self))}")
        return self[name]


ACTORS = Registry("actor", {
    "mlp": "emfac.modules.actors:mlp_actor",
    "rule_based": "emfac.envs:rule_based_actor",
    "planner": "emfac.envs:planner_actor",
    "planner_obs": "emfac.envs:planner_obs_actor",
})

CRITIC_INPUTS = Registry("critic input builder", {
    "local": "emfac.modules.critic_inputs:local_obs_action",
    "global": "emfac.modules.critic_inputs:global_state_joint_action",
    "global_obs": "emfac.modules.critic_inputs:global_state_joint_obs",
    "agent_global": "emfac.modules.critic_inputs:agent_global_state",
    "local_state": "emfac.modules.critic_inputs:local_obs_action_state",
    "mtmf": "emfac.modules.mean_field:make_mean_field_builder",
    "mtmf_attention": "emfac.modules.mean_field:make_attention_builder",
    "emfac": "emfac.modules.emfac_critic_inputs:emfac_input",
    "emfac_wo_att_s": "emfac.modules.emfac_critic_inputs:emfac_wo_att_s_input",
    "emfac_wo_att_a": "emfac.modules.emfac_critic_inputs:emfac_wo_att_a_input",
    "emfac_wo_att_as": "emfac.modules.emfac_critic_inputs:emfac_wo_att_as_input",
})

LOSSES = Registry("loss", {
    "td3": "emfac.losses:td3_loss",
    "td3_stock": "emfac.losses:td3_stock_loss",
    "ddpg": "emfac.losses:ddpg_loss",
    "imitation": "emfac.losses.imitation:imitation_loss",
    "td3_team": "emfac.losses.team:td3_team_loss",
    "ddpg_team": "emfac.losses.team:ddpg_team_loss",
})

# the learner of each algorithm (algo.name); the independent and centralised TD3 / DDPG
# variants differ only in their critic input, so they share one learner
_OFF_POLICY = "emfac.learners.base:OffPolicyLearner"
_EMFAC = "emfac.learners.emfac:EMFACLearner"
LEARNERS = Registry("learner", {
    "iddpg": _OFF_POLICY, "itd3": _OFF_POLICY, "maddpg": _OFF_POLICY, "matd3": _OFF_POLICY,
    "mtmfac": _OFF_POLICY,
    "haddpg": "emfac.learners.hatd3:HALearner", "hatd3": "emfac.learners.hatd3:HALearner",
    "emfac": _EMFAC, "emfac_wo_att_s": _EMFAC, "emfac_wo_att_a": _EMFAC,
    "emfac_wo_att_as": _EMFAC, "emfac_wo_emf": _EMFAC,
    "dagger": "emfac.learners.dagger:DAggerLearner",
})
