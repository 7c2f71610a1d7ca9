"""Thin wrappers that configure TorchRL's TD3Loss / DDPGLoss for the ``defenders`` group.

Every wrapper returns an :class:`OffPolicyLoss`: the TorchRL loss module plus the two
callables the trainer needs (``value_loss``, ``actor_loss``), the parameter groups, and the
policy delay. The trainer only talks to this interface.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import DDPGLoss, TD3Loss, ValueEstimators

from emfac.modules.critics import STATE_ACTION_VALUE
from emfac.registry import LOSSES

GROUP_KEYS = {
    "action": ("defenders", "action"),
    "state_action_value": STATE_ACTION_VALUE,
    "reward": ("defenders", "reward"),
    "done": ("defenders", "done"),
    "terminated": ("defenders", "terminated"),
}


@dataclass
class OffPolicyLoss:
    module: torch.nn.Module  # the TorchRL LossModule (holds params and target params)
    value_loss: Callable  # td -> scalar critic loss
    actor_loss: Callable  # td -> scalar actor loss
    actor_params: list
    critic_params: list
    policy_delay: int  # actor and target update every `policy_delay` critic updates


class ActorWithContext(TensorDictModuleBase):
    """The actor, declaring as inputs the extra keys the critic reads (e.g. ``"state"``).

    TorchRL's TD3Loss/DDPGLoss build the next-step tensordict from the *actor's* in_keys
    only, so a centralised critic would not find ``("next", "state")``. This wrapper adds
    those keys to ``in_keys`` and otherwise is the actor (same parameters).
    """

    def __init__(self, actor, extra_keys):
        super().__init__()
        self.actor = actor
        self.in_keys = list(actor.in_keys) + [k for k in extra_keys if k not in actor.in_keys]
        self.out_keys = list(actor.out_keys)

    def forward(self, td):
        return self.actor(td)


def with_critic_context(actor, qvalue):
    produced = set(actor.out_keys)
    extra = [k for k in qvalue.in_keys if k not in produced and k not in actor.in_keys]
    return ActorWithContext(actor, extra) if extra else actor


def _params(module, name):
    return list(getattr(module, name).values(True, True))


class TD3LossQ1Actor(TD3Loss):
    """TorchRL's TD3Loss whose actor loss evaluates only the first critic.

    TD3's actor maximises Q1 alone; the stock ``actor_loss`` runs both twin critics (and
    backpropagates through both) and keeps ``[0]``. Same value, about half the critic
    work of the actor step (docs/trainer.md, profile).
    """

    def actor_loss(self, tensordict):
        weights = self._maybe_get_priority_weight(tensordict)
        td = tensordict.select(*self.actor_network.in_keys, strict=False)
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            td = self.actor_network(td)
        td = td.select(*self.qvalue_network.in_keys, strict=False)
        q1_params = self._cached_detach_qvalue_network_params[0]
        with q1_params.to_module(self.qvalue_network, preserve_module_state=False):
            q = self.qvalue_network(td).get(self.tensor_keys.state_action_value).squeeze(-1)
        loss = self._reduce_loss(-q, tensordict=tensordict, weights=weights)
        return loss, {"state_action_value_actor": q.detach()}


@LOSSES.register("td3")
def td3_loss(actor, qvalue, action_spec, cfg, cls=TD3LossQ1Actor) -> OffPolicyLoss:
    a = cfg.algo
    loss = cls(
        with_critic_context(actor, qvalue), qvalue, action_spec=action_spec, num_qvalue_nets=a.num_qvalue_nets,
        policy_noise=a.policy_noise, noise_clip=a.noise_clip, loss_function=a.loss_function,
        deactivate_vmap=not a.vmap_critics,
    )
    loss.set_keys(**GROUP_KEYS)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.trainer.gamma)
    return OffPolicyLoss(
        module=loss,
        value_loss=lambda td: loss.value_loss(td)[0],
        actor_loss=lambda td: loss.actor_loss(td)[0],
        actor_params=_params(loss, "actor_network_params"),
        critic_params=_params(loss, "qvalue_network_params"),
        policy_delay=a.policy_delay,
    )


@LOSSES.register("td3_stock")
def td3_stock_loss(actor, qvalue, action_spec, cfg) -> OffPolicyLoss:
    """Unmodified TorchRL TD3Loss (both critics in the actor step), for comparison."""
    return td3_loss(actor, qvalue, action_spec, cfg, cls=TD3Loss)


@LOSSES.register("ddpg")
def ddpg_loss(actor, qvalue, action_spec, cfg) -> OffPolicyLoss:
    a = cfg.algo
    loss = DDPGLoss(with_critic_context(actor, qvalue), qvalue, loss_function=a.loss_function, delay_actor=True)
    keys = {k: v for k, v in GROUP_KEYS.items() if k != "action"}  # DDPG reads the actor out_key
    loss.set_keys(**keys)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.trainer.gamma)
    return OffPolicyLoss(
        module=loss,
        value_loss=lambda td: loss.loss_value(td)[0],
        actor_loss=lambda td: loss.loss_actor(td)[0],
        actor_params=_params(loss, "actor_network_params"),
        critic_params=_params(loss, "value_network_params"),
        policy_delay=a.policy_delay,
    )


__all__ = ["GROUP_KEYS", "OffPolicyLoss", "ddpg_loss", "td3_loss"]

import emfac.losses.representation  # noqa: F401  (registers the EMFAC aux loss)
