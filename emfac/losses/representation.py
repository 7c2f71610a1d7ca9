"""EMFAC's representation loss: trains E_a, D_s (Eq. L1) and f_att, D_R (Eq. L2) from replay.

``RepresentationLoss(components)`` is an ``nn.Module`` with its own Adam optimiser (the
modules it trains belong to whoever made them: the EMFAC learner, which saves them):

* ``losses(td)`` -> ``{"loss_state_decoder": L1, "loss_reward_decoder": L2}`` (with grad);
* ``forward(td)`` / ``__call__``: one optimiser step on L1 + L2 unless frozen, returns the
  detached losses as a dict (``{}`` once frozen, or on a skipped update); after
  ``freeze_after`` steps it freezes E_a, D_s, f_att, D_R (``requires_grad_(False)``) for good.

It reads a replay sample: ``("defenders", "observation")``, ``("defenders", "action")``,
``("next", "defenders", "observation")`` and ``("next", "defenders", "reward")``; the dynamics
type is read back from the observation. Its optimiser state and step count travel in its
``state_dict()`` (``get_extra_state``).

The EMFAC learner (``emfac/learners/emfac.py``) calls it with the same minibatch right after
each RL update (Algorithm 1's alternation).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from emfac.modules.attention import attention_reward_loss
from emfac.modules.borrowed import Borrowed
from emfac.modules.emfac_critic_inputs import EMFACComponents
from emfac.modules.high_level_action import ACTION, OBS, mean_over_neighbours

NEXT_OBS = ("next", *OBS)
NEXT_REWARD = ("next", "defenders", "reward")


class RepresentationLoss(nn.Module):
    """E_a, D_s, f_att and D_R trained on replay samples (Algorithm 1's alternation).

    Its losses appear in the trainer's ``metrics.csv`` under ``metric_keys`` (empty once
    frozen).

    Args:
        components: the shared :class:`EMFACComponents` (E_a, D_s, f_att, D_R).
        lr: Adam learning rate.
        freeze_after: steps before freezing (``None``: never freeze; ``0``: frozen at once).
        every: step on every ``every``-th call (the others return ``{}``).
        train_encoder / train_attention: which half to train (an ablation whose critic does
            not use attention need not train f_att).
        huber_delta: the Huber loss's delta.
        on_freeze: called once when the modules freeze (also when a frozen state is loaded).
    """

    metric_keys = ("loss_state_decoder", "loss_reward_decoder")

    def __init__(self, components: EMFACComponents, lr: float = 1e-3,
                 freeze_after: int | None = 5000, every: int = 1, train_encoder: bool = True,
                 train_attention: bool = True, huber_delta: float = 1.0, on_freeze=None,
                 obs_key=OBS, action_key=ACTION, next_obs_key=NEXT_OBS, reward_key=NEXT_REWARD):
        super().__init__()
        self._components = Borrowed(components)
        self.freeze_after = None if freeze_after is None else int(freeze_after)
        self.every = max(1, int(every))
        self.train_encoder, self.train_attention = bool(train_encoder), bool(train_attention)
        self.huber_delta = float(huber_delta)
        self.on_freeze, self._announced = on_freeze, False
        self.keys = {"obs": obs_key, "action": action_key, "next_obs": next_obs_key, "reward": reward_key}
        params = []
        if self.train_encoder:
            params += list(components.encoder.parameters()) + list(components.state_decoder.parameters())
        if self.train_attention:
            params += list(components.attention.parameters()) + list(components.reward_decoder.parameters())
        self.params = params
        self.optimizer = torch.optim.Adam(params, lr=lr) if params else None
        self.steps = 0  # optimiser steps taken
        self.calls = 0
        if self.frozen:
            self.freeze()

    @property
    def components(self) -> EMFACComponents:
        return self._components.module

    @property
    def frozen(self) -> bool:
        return not self.params or (self.freeze_after is not None and self.steps >= self.freeze_after)

    def freeze(self) -> None:
        for p in self.components.parameters():
            p.requires_grad_(False)
        if self.on_freeze is not None and not self._announced:
            self._announced = True
            self.on_freeze()

    # -- the two losses -------------------------------------------------------------------------
    def state_loss(self, obs, action, next_obs) -> torch.Tensor:
        """Eq. L1: Huber(D_s(mean_{j in N(i)} E_a(a_j, type_j), s_i), s'_i), mean over i, dims."""
        c = self.components
        a_hat = c.encoder.encode(action, c.types(obs))
        ma = mean_over_neighbours(a_hat, None, c.neighbourhood.mask(obs),
                                  by_matrix=c.fused_pairs)
        own = a_hat if c.state_decoder.own_action_dim else None
        pred = c.state_decoder.decode(ma, obs, own)
        return F.huber_loss(pred, next_obs, delta=self.huber_delta)

    def reward_loss(self, obs, action, reward) -> torch.Tensor:
        """Eq. L2: MSE(D_R(s_hat_i, a_i), r_i) with s_hat_i weighted by f_att's dense softmax."""
        c = self.components
        return attention_reward_loss(c.attention, c.reward_decoder, obs, action, reward)

    def losses(self, td) -> dict:
        k = self.keys
        obs, action = td.get(k["obs"]), td.get(k["action"])
        out = {}
        if self.train_encoder:
            out["loss_state_decoder"] = self.state_loss(obs, action, td.get(k["next_obs"]))
        if self.train_attention:
            out["loss_reward_decoder"] = self.reward_loss(obs, action, td.get(k["reward"]))
        return out

    # -- one alternating step -------------------------------------------------------------------
    def forward(self, td) -> dict:
        if self.frozen:
            return {}
        self.calls += 1
        if (self.calls - 1) % self.every:
            return {}
        out = self.losses(td)
        total = sum(out.values())
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        self.steps += 1
        if self.frozen:
            self.freeze()
        return {k: v.detach() for k, v in out.items()}

    # -- checkpoints: optimiser state and counters ride in the module's state_dict ----------
    def get_extra_state(self):
        return {"steps": self.steps, "calls": self.calls,
                "optimizer": self.optimizer.state_dict() if self.optimizer else {}}

    def set_extra_state(self, state):
        self.steps, self.calls = int(state["steps"]), int(state["calls"])
        if self.optimizer is not None and state["optimizer"]:
            self.optimizer.load_state_dict(state["optimizer"])
        if self.frozen:
            self.freeze()


__all__ = ["RepresentationLoss"]
