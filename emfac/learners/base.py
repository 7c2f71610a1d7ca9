"""What every learner shares: the optimiser, one gradient step, and the TD3/DDPG update.

A learner turns replay samples into better actors. It owns its critic, its loss, its
optimisers and its update rule, and the trainer only calls

* ``update(td) -> dict`` of detached metrics, once per gradient update;
* ``state_dict()`` / ``load_state_dict()`` (``nn.Module``'s: the modules it owns, with the
  optimisers' states and its update count as extra state);
* ``attach_replay(replay)`` once the replay exists (a learner may ask it to store a feature
  per frame), ``labeler`` (run on every collected step before the actor acts, or ``None``),
  ``replay_keys`` (the root keys the labeler writes), ``needs_one_step`` (an n-step replay
  also keeps the one-step reward and next observation, ``emfac.replay.ONE_STEP``) and
  ``metric_keys`` (extra columns of ``metrics.csv``).

:class:`OffPolicyLearner` is the update of DDPG and TD3 (Lillicrap et al., 2016; Fujimoto et
al., 2018) with the critic input and loss the recipe names: one critic step per update, the
actor and the target networks every ``algo.policy_delay`` updates. IDDPG, ITD3, MADDPG, MATD3
and MTMFAC are this learner with another critic input; HATD3, EMFAC and DAgger have their own
(``emfac/learners/``).

>>> from emfac.recipes import compose
>>> from emfac.trainer import Trainer
>>> tiny = ["env.num_envs=2", "trainer.batch_size=8", "trainer.progress=false"]
>>> learner = Trainer(compose("itd3_2v2", tiny)).learner
>>> type(learner).__name__, learner.loss.policy_delay
('OffPolicyLearner', 2)
"""
from __future__ import annotations

import torch
from torch import nn
from torchrl.objectives import SoftUpdate

from emfac.compiled import compiled_losses
from emfac.errors import RecipeError
from emfac.registry import LOSSES


def make_optimizer(params, lr):
    """Adam, fused where this torch build has it."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # fused unsupported here
        return torch.optim.Adam(params, lr=lr, foreach=True)


def gradient_step(loss: torch.Tensor, optimizer, params, max_grad_norm=None) -> torch.Tensor:
    """``loss.backward()``, the gradient norm clipped to ``max_grad_norm`` (when set), one
    ``optimizer`` step; returns the detached loss."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    clip_gradients(params, max_grad_norm)
    optimizer.step()
    return loss.detach()


def clip_gradients(params, max_grad_norm=None) -> None:
    if max_grad_norm:
        torch.nn.utils.clip_grad_norm_(params, float(max_grad_norm))


def make_loss(cfg, actor, qvalue, action_spec):
    """The recipe's ``algo.loss`` (an :class:`emfac.losses.OffPolicyLoss`), its two losses
    compiled when ``trainer.compile`` names a mode (emfac/compiled.py)."""
    loss = LOSSES.get_or_raise(cfg.algo.loss)(actor, qvalue, action_spec, cfg)
    return compiled_losses(loss, cfg.trainer.compile)


def check_choice(cfg, key: str, allowed) -> str:
    """``cfg.algo.<key>``, refused with a RecipeError naming the learner's choices."""
    value = cfg.algo[key]
    if value not in allowed:
        raise RecipeError(f"recipe {cfg.recipe!r}: algo.{key}={value!r} is not one that the "
                          f"{cfg.algo.name} learner has; it has {', '.join(allowed)}")
    return value


class Learner(nn.Module):
    """The learner interface (module docstring) and its bookkeeping: ``updates`` (gradient
    updates taken) and the optimisers in ``optimizers`` (name -> optimiser), both saved as
    this module's extra state."""

    replay_keys: tuple = ()
    metric_keys: tuple = ()
    needs_one_step: bool = False
    obs_feature_bytes: int = 0  # float32 bytes per stored observation it asks the replay for
    # the algo.loss values whose update takes trainer.agent_rows and trainer.live_rows
    agent_rows_losses: tuple = ()

    def __init__(self, info: dict, cfg):
        super().__init__()
        self.cfg, self.info = cfg, info
        self.labeler = None  # an instance attribute: a module assigned later is registered
        self.updates = 0
        self.optimizers: dict = {}
        # rows of defenders done when they acted enter no loss; the replay keeps the flag
        self.store_acting = bool(cfg.algo.mask_done_agents)
        for key, value, off in (("agent_rows", cfg.trainer.agent_rows, None),
                                ("live_rows", cfg.trainer.live_rows, False)):
            if value != off and cfg.algo.loss not in self.agent_rows_losses:
                takes = (f"algo.loss={' or '.join(self.agent_rows_losses)}"
                         if self.agent_rows_losses else "none")
                raise RecipeError(
                    f"recipe {cfg.recipe!r}: trainer.{key}={value} is not taken by the "
                    f"{cfg.algo.name} learner with algo.loss={cfg.algo.loss} (it takes "
                    f"{takes}); leave trainer.{key}={'null' if off is None else 'false'}")

    def attach_replay(self, replay) -> None:
        """Called once with the trainer's replay; nothing to do by default."""

    def update(self, td) -> dict:
        raise NotImplementedError

    def get_extra_state(self):
        return {"updates": self.updates,
                **{name: opt.state_dict() for name, opt in self.optimizers.items()}}

    def set_extra_state(self, state):
        self.updates = int(state["updates"])
        for name, opt in self.optimizers.items():
            opt.load_state_dict(state[name])


class OffPolicyLearner(Learner):
    """DDPG / TD3 with the recipe's critic input and loss (``algo.loss``: an
    ``emfac.registry.LOSSES`` entry with a critic).

    Attributes: ``critic_input`` (the critic's input builder), ``loss`` (the
    :class:`emfac.losses.OffPolicyLoss`), ``actor_opt``, ``critic_opt``, ``target_updater``.
    """

    losses: tuple = ("td3", "td3_stock", "ddpg")
    actor_updates: tuple = ("simultaneous",)
    agent_rows_losses: tuple = ("td3",)  # TwinCriticTD3Loss draws the rows (losses/td3.py)

    def __init__(self, info: dict, cfg, actor, builder=None):
        super().__init__(info, cfg)
        from emfac.modules.critics import make_qvalue

        check_choice(cfg, "loss", self.losses)
        check_choice(cfg, "actor_update", self.actor_updates)
        self.check_aux_losses(cfg)
        self.max_grad_norm = cfg.trainer.max_grad_norm
        qvalue = make_qvalue(info, cfg, builder)
        # the critic's parameters live in the loss (TorchRL's functional copies); its input
        # builder holds none, so the learner keeps that alone
        self.critic_input = qvalue[0]
        self.loss = make_loss(cfg, actor, qvalue, info["action_spec"])
        self.loss_module = self.loss.module  # registered: its parameters are this learner's
        self.target_updater = SoftUpdate(self.loss.module, tau=float(cfg.trainer.tau))
        self.actor_opt = make_optimizer(self.loss.actor_params, cfg.trainer.actor_lr)
        self.critic_opt = make_optimizer(self.loss.critic_params, cfg.trainer.critic_lr)
        self.optimizers = {"actor_opt": self.actor_opt, "critic_opt": self.critic_opt}

    def check_aux_losses(self, cfg) -> None:
        if list(cfg.algo.aux_losses):
            raise RecipeError(f"recipe {cfg.recipe!r}: the {cfg.algo.name} learner has no "
                              f"auxiliary losses (algo.aux_losses={list(cfg.algo.aux_losses)})")

    def update(self, td) -> dict:
        self.critic_input.prepare(td)  # what the critic step and the actor step both read
        loss_critic = gradient_step(self.loss.value_loss(td), self.critic_opt,
                                    self.loss.critic_params, self.max_grad_norm)
        self.updates += 1
        out = {"loss_critic": loss_critic}
        if self.updates % self.loss.policy_delay == 0:
            out["loss_actor"] = self.actor_step(td)
            self.target_updater.step()
        return out

    def actor_step(self, td) -> torch.Tensor:
        """Every agent's actor, one step together on the summed actor loss."""
        return gradient_step(self.loss.actor_loss(td), self.actor_opt, self.loss.actor_params,
                             self.max_grad_norm)


__all__ = ["Learner", "OffPolicyLearner", "check_choice", "clip_gradients", "gradient_step",
           "make_loss", "make_optimizer"]
