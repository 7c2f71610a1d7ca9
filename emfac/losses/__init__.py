"""Thin wrappers that configure the TD3 loss (``emfac/losses/td3.py``, on TorchRL's public
pieces) and TorchRL's DDPGLoss for the ``defenders`` group.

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

from emfac.losses.td3 import TwinCriticTD3Loss
from emfac.modules.critics import STATE_ACTION_VALUE
from emfac.replay import ACTING_KEY, STEPS_KEY, TEAM_STEPS_KEY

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
    value_loss: Callable | None  # td -> scalar critic loss; None: no critic (imitation)
    actor_loss: Callable  # td -> scalar actor loss
    actor_params: list
    critic_params: list
    policy_delay: int  # actor and target update every `policy_delay` critic updates
    # run on every collected step before the actor acts (writes what the loss reads later,
    # such as a teacher's action), and the root keys it writes, which the replay then keeps
    labeler: TensorDictModuleBase | None = None
    replay_keys: tuple = ()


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


def action_penalty(actions: torch.Tensor, coef: float) -> torch.Tensor:
    """``coef * mean(a^2)`` over every entry of ``actions`` (Andrychowicz et al., 2017, HER's
    ``action_l2``): keeps the tanh actor off its saturation, where its gradient vanishes and
    the policy can no longer move back. The joint actor step and HATD3's per-agent steps
    (``emfac/learners/sequential.py``) both add this one.

    >>> action_penalty(torch.tensor([[0.5, -1.0]]), 0.1)
    tensor(0.0625)
    """
    return coef * actions.pow(2).mean()


def current_actions(loss, td) -> torch.Tensor:
    """The current actor's actions on ``td`` (with the loss's actor parameters)."""
    actor = loss.actor_network
    with loss.actor_network_params.to_module(actor, preserve_module_state=False):
        out = actor(td.select(*actor.in_keys, strict=False))
    return out.get(actor.out_keys[0])


def offpolicy(loss, value_loss, actor_loss, critic_params: str, keys: dict, cfg,
              per_agent: bool = True) -> OffPolicyLoss:
    """Give a TorchRL loss the group's keys and a TD(0) estimator, and wrap it for the trainer:
    ``value_loss`` / ``actor_loss`` are the loss's own methods (returning ``(loss, info)``);
    ``algo.action_penalty`` > 0 adds :func:`action_penalty` to the actor loss.

    ``algo.mask_done_agents``: the agent-rows of defenders that were done when they acted
    enter neither loss (TorchRL's ``loss_mask_key`` on the replay's ``ACTING_KEY``; HARL masks
    them too). A team loss (``per_agent=False``) has one row per transition and no mask.
    With ``trainer.n_step`` > 1 the replay's rewards are n-step sums and the estimator
    discounts the bootstrap by ``gamma ** k`` (``emfac.replay.STEPS_KEY``)."""
    loss.set_keys(**keys)
    loss.loss_mask_key = ACTING_KEY if (per_agent and cfg.algo.mask_done_agents) else None
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.trainer.gamma)
    # an n-step replay's bootstrap lies k steps ahead: TD(0) discounts it by gamma ** k
    loss.value_estimator.set_keys(steps_to_next_obs=STEPS_KEY if per_agent else TEAM_STEPS_KEY)
    coef = float(cfg.algo.action_penalty)

    def actor_step_loss(td):
        out = actor_loss(td)[0]
        return out + action_penalty(current_actions(loss, td), coef) if coef > 0 else out

    return OffPolicyLoss(
        module=loss,
        value_loss=lambda td: value_loss(td)[0],
        actor_loss=actor_step_loss,
        actor_params=_params(loss, "actor_network_params"),
        critic_params=_params(loss, critic_params),
        policy_delay=cfg.algo.policy_delay,
    )


def td3_loss(actor, qvalue, action_spec, cfg, cls=None) -> OffPolicyLoss:
    """TD3 on the project's :class:`TwinCriticTD3Loss` (``cls``: another loss class with
    TorchRL's ``TD3Loss`` signature, such as ``TD3Loss`` itself)."""
    cls = cls or TwinCriticTD3Loss
    a = cfg.algo
    # the stock loss has no agent rows (the learner refuses trainer.agent_rows with it)
    rows = ({"agent_rows": cfg.trainer.agent_rows, "live_rows": cfg.trainer.live_rows}
            if cls is TwinCriticTD3Loss else {})
    loss = cls(
        with_critic_context(actor, qvalue), qvalue, action_spec=action_spec, num_qvalue_nets=a.num_qvalue_nets,
        policy_noise=a.policy_noise, noise_clip=a.noise_clip, loss_function=a.loss_function,
        deactivate_vmap=not a.vmap_critics, **rows,
    )
    return offpolicy(loss, loss.value_loss, loss.actor_loss, "qvalue_network_params",
                     GROUP_KEYS, cfg)


def td3_stock_loss(actor, qvalue, action_spec, cfg) -> OffPolicyLoss:
    """Unmodified TorchRL TD3Loss (both critics in the actor step), for comparison."""
    return td3_loss(actor, qvalue, action_spec, cfg, cls=TD3Loss)


def ddpg_loss(actor, qvalue, action_spec, cfg) -> OffPolicyLoss:
    a = cfg.algo
    loss = DDPGLoss(with_critic_context(actor, qvalue), qvalue, loss_function=a.loss_function, delay_actor=True)
    keys = {k: v for k, v in GROUP_KEYS.items() if k != "action"}  # DDPG reads the actor out_key
    return offpolicy(loss, loss.loss_value, loss.loss_actor, "value_network_params", keys, cfg)


__all__ = ["GROUP_KEYS", "OffPolicyLoss", "TwinCriticTD3Loss", "action_penalty",
           "current_actions", "ddpg_loss", "offpolicy", "td3_loss"]
