"""Actor update rules beyond the trainer's ``simultaneous`` one: HADDPG / HATD3's sequential
heterogeneous-agent update (Zhong et al., JMLR 2024; HARL's ``OffPolicyHARunner.train``).

``SequentialActorUpdate`` (``algo.actor_update: sequential``; ``sequential_fixed`` for the
fixed order 0..n-1, HARL's ``fixed_order: True``) is the HATD3 / HADDPG learner's actor step
(``emfac/learners/hatd3.py``): n steps, one per defender, in a fresh random permutation at
every actor update, where the other learners take one joint step:

1. ``a = pi(o)`` for all agents with the current actors, one batched call, no grad;
2. for ``k`` in the permutation: ``a[k] = pi_k(o_k)`` with grad (agent k's slice of the stacked
   actor only); ``L_k = -mean Q_k(s, a)`` where ``a`` holds the *new* actions of the agents
   updated earlier in this round and the current ones of the others (never the buffer's);
   one Adam step on agent k's parameters only; ``a[k] = pi_k(o_k)`` again with the updated
   actor (no grad), for the agents that follow.

Everything else (critic step, TD3's target smoothing per agent, policy delay, soft updates in
the delayed step) is the shared off-policy update's and the loss's, so this file and the team
critic (``emfac/modules/team_critic.py``, ``emfac/losses/team.py``) are the whole difference from MADDPG/MATD3.

Shared actor (``algo.share_params=true``, HARL's ``share_param``, where every agent's actor
is the same object): the same round, each step an Adam step of the one shared network on
agent k's rows, so the network takes n steps per round; the agents not yet updated keep the
round's first actions, as in HARL.

Per-agent optimiser: the actors are stacked (one tensor per layer, agent on dim 0). The rule
makes its optimiser a :class:`SlicewiseAdam`, whose ``step(agent=k)`` updates only
slice k of every parameter and of its moments, with one step counter per agent: exactly n
independent ``torch.optim.Adam`` (HARL's one optimiser per actor), while the joint Adam would
decay every agent's moments at every agent's step. It is an ``Optimizer``, so the learner's
checkpoint carries it.

Cost: each agent step evaluates agent k's actor slice only and agent k's critic only (Q_k's
slice of a per-agent critic, or the one team critic with its state part computed once per
round); still n small forward/backward passes and n optimiser steps: measured 2.5-4x the
simultaneous update on the same critic at 10-50 per side (docs/algorithms.md).
"""
from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import nn

from emfac.learners.base import clip_gradients, make_optimizer
from emfac.losses import action_penalty
from emfac.modules.critic_inputs import ACTION, CRITIC_INPUT, OBS
from emfac.replay import ACTING_KEY


# -- slice-wise Adam ----------------------------------------------------------------------
class SlicewiseAdam(torch.optim.Optimizer):
    """Adam over stacked per-agent parameters (agent on dim 0), one optimiser per slice.

    ``step(agent=k)`` reads ``p.grad[k]`` and updates ``p[k]``, ``exp_avg[k]``,
    ``exp_avg_sq[k]`` and ``step[k]``; the other slices are untouched (their moments are not
    decayed). ``step()`` (``agent=None``) updates every slice, each with its own counter.
    Bit-for-bit the update of ``torch.optim.Adam`` (no weight decay, no amsgrad) run on the
    slice alone.
    """

    def __init__(self, params, n_agents: int, lr: float = 1e-3, betas=(0.9, 0.999),
                 eps: float = 1e-8):
        super().__init__(params, {"lr": lr, "betas": tuple(betas), "eps": eps})
        self.n_agents = int(n_agents)
        for g in self.param_groups:
            for p in g["params"]:
                if p.shape[:1] != (self.n_agents,):
                    raise ValueError(f"parameter of shape {tuple(p.shape)} is not stacked "
                                     f"over {self.n_agents} agents on dim 0")

    @torch.no_grad()
    def step(self, closure=None, agent: int | None = None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        sl = slice(None) if agent is None else slice(int(agent), int(agent) + 1)
        for g in self.param_groups:
            lr, (b1, b2), eps = g["lr"], g["betas"], g["eps"]
            for p in g["params"]:
                if p.grad is None:
                    continue
                st = self.state[p]
                if not st:
                    st["step"] = torch.zeros(self.n_agents, dtype=torch.float64)
                    st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                grad = p.grad[sl]
                m, v = st["exp_avg"][sl], st["exp_avg_sq"][sl]  # views
                st["step"][sl] += 1
                t = st["step"][sl]
                m.lerp_(grad, 1 - b1)
                v.mul_(b2).addcmul_(grad, grad, value=1 - b2)
                shape = (-1,) + (1,) * (p.dim() - 1)
                bc1 = (1 - b1 ** t).to(p.dtype).view(shape)
                bc2_sqrt = (1 - b2 ** t).sqrt().to(p.dtype).view(shape)
                denom = (v.sqrt() / bc2_sqrt).add_(eps)
                p[sl].addcdiv_(m, denom * bc1, value=-lr)
        return loss


# -- one agent's slice of a stacked network -----------------------------------------------
def agent_forward(mlp: nn.Module, x: torch.Tensor, k: int, n_agents: int) -> torch.Tensor:
    """Agent ``k``'s network of a stacked per-agent network on ``x`` ``(*B, in)`` ->
    ``(*B, out)``.

    A network that has ``agent_forward(x, k)`` (:class:`PerAgentMLP`: slice k of each
    weight stack, 1/n of the work) runs agent k's part alone; any other per-agent module
    (TorchRL's ``MultiAgentMLP``) runs for all agents on ``x`` broadcast to every agent and
    agent k's output is kept (correct, n times the work).
    """
    if hasattr(mlp, "agent_forward"):
        return mlp.agent_forward(x, k)
    xs = x.unsqueeze(-2).expand(*x.shape[:-1], n_agents, x.shape[-1])
    return mlp(xs)[..., k, :]


def _actor_mlp(actor) -> nn.Module:
    """The stacked per-agent network inside the trainer's actor (a TensorDictModule)."""
    return getattr(actor, "module", actor)


# -- the sequential (heterogeneous-agent) update rule -------------------------------------
class SequentialActorUpdate:
    """HARL's sequential actor update over stacked actors and the learner's critic.

    Args:
        actor: the stacked per-agent actor (a TensorDictModule writing ``ACTION``).
        loss: the learner's :class:`emfac.losses.OffPolicyLoss` (its critic and its
            ``actor_params``).
        n_agents: n.
        lr: the actors' learning rate.
        action_penalty: ``algo.action_penalty``, the coefficient of
            :func:`emfac.losses.action_penalty` on agent k's action.
        max_grad_norm: the gradient clip, or ``None``.
        fixed_order: ``True``: agents 0..n-1 every time; ``False``: ``torch.randperm`` (the
            global torch RNG, so checkpoint/resume reproduces the order) at every update.
        mask_done_agents: ``algo.mask_done_agents``: agent k's Q term is the mean over the
            rows where agent k was live when it acted (the replay's ``ACTING_KEY``), as the
            joint step's loss mask and HARL's ``use_policy_active_masks``; the penalty, as in
            the joint step, is over every row.

    ``optimizer``: a :class:`SlicewiseAdam` over the stacked actors (one Adam per agent), or
    one Adam when the actor is shared. Critic used for agent k: the first (Q1) of TD3's twin
    critics or DDPG's critic, with the loss's detached parameters; agent k's own head ``Q_k``
    of a per-agent critic (``critic_input: global``: every agent's Q_k sees the global state
    and the joint action), or the single output of a team critic (a critic whose value has
    no agent dim). ``last_order`` holds the permutation of the last call (tests, logs).
    """

    def __init__(self, actor, loss, n_agents: int, lr: float, action_penalty: float = 0.0,
                 max_grad_norm=None, fixed_order: bool = False, mask_done_agents: bool = False):
        self.actor, self.loss = actor, loss
        self.mask_done_agents = bool(mask_done_agents)
        self.fixed_order = bool(fixed_order)
        self.n = int(n_agents)
        self.actor_mlp = _actor_mlp(actor)
        self.shared = bool(getattr(self.actor_mlp, "share_params", False))
        # one Adam per agent slice (see SlicewiseAdam); a shared actor is one network
        self.optimizer = (make_optimizer(loss.actor_params, lr) if self.shared
                          else SlicewiseAdam(loss.actor_params, self.n, lr=float(lr)))
        self.penalty = float(action_penalty)
        self.max_grad_norm = max_grad_norm
        self.last_order: list[int] = []

    def order(self) -> list[int]:
        if self.fixed_order:
            return list(range(self.n))
        return torch.randperm(self.n).tolist()

    # -- pieces (also used by tests) --------------------------------------------------------
    def actions(self, obs: torch.Tensor) -> torch.Tensor:
        """All agents' actions with the current actors, one batched call: ``(*B, n, act)``."""
        return self.actor(TensorDict({OBS: obs}, batch_size=obs.shape[:-2])).get(ACTION)

    def agent_action(self, obs: torch.Tensor, k: int) -> torch.Tensor:
        """Agent k's action from its own actor slice (or the shared actor), ``(*B, act)``."""
        return agent_forward(self.actor_mlp, obs[..., k, :], k, self.n)

    def _critic(self):
        m = self.loss.module
        if hasattr(m, "qvalue_network"):  # TD3: Q1 of the twin critics
            return m.qvalue_network, m.qvalue_network_params.detach()[0]
        return m.value_network, m.value_network_params.detach()  # DDPG

    def agent_value(self, net, td, joint: torch.Tensor, k: int) -> torch.Tensor:
        """Q_k(s, joint) ``(*B,)`` (inside the critic's ``to_module`` context)."""
        td = td.select(*net.in_keys, strict=False)
        td.set(ACTION, joint)
        mods = list(net.module) if hasattr(net, "module") else [net]
        builder, head = mods[0], mods[-1]
        inner = getattr(head, "module", head)
        if (len(mods) == 2 and getattr(head, "in_keys", None) == [CRITIC_INPUT]
                and hasattr(inner, "agent_forward")):
            if getattr(builder, "same_for_every_agent", False):
                # the one row every agent's critic sees, built once: (*B, D). (Building the
                # expanded (*B, n, D) and taking a row costs an (*B, n, D) zero-fill and sum in
                # every backward: 3x the whole step at 20 per side.)
                x = torch.cat([builder.context(td), joint.flatten(-2)], -1)
            else:
                x = builder(td).get(CRITIC_INPUT)[..., k, :]
            return inner.agent_forward(x, k).squeeze(-1)
        out = net(td)
        key = net.out_keys[-1]
        q = out.get(key)
        if q.dim() >= 2 and q.shape[-2] == self.n and key[0] == "defenders":
            q = q[..., k, :]
        return q.reshape(q.shape[: len(td.batch_size)])

    def value_fn(self, net, td):
        """``(joint, k) -> Q_k(s, joint)`` for one round (inside the critic's ``to_module``).

        Team critic on ``global`` (or ``global_obs``) inputs: the first layer's state part
        ``W_s s + b`` is the same for all n steps of a round (the state and the critic do not
        change), so it is computed once; each step then costs the joint-action part and the
        hidden layers only. Anything else: :meth:`agent_value`.
        """
        mods = list(net.module) if hasattr(net, "module") else [net]
        head = getattr(mods[-1], "module", mods[-1])
        split = getattr(head, "first_layer", lambda: None)() \
            if len(mods) == 2 and getattr(mods[0], "same_for_every_agent", False) else None
        if split is not None:
            first, rest = split
            state = mods[0].context(td)  # the state (and the observations for global_obs)
            S = state.shape[-1]
            with torch.no_grad():
                c = torch.nn.functional.linear(state, first.weight[:, :S], first.bias)
            w_a = first.weight[:, S:]

            def q(joint, k):
                return rest(c + joint.flatten(-2) @ w_a.t()).squeeze(-1)

            return q
        return lambda joint, k: self.agent_value(net, td, joint, k)

    @staticmethod
    def _mean(q: torch.Tensor, live, k: int) -> torch.Tensor:
        """The mean of ``q`` ``(*B,)`` over all rows, or over agent k's live rows."""
        if live is None:
            return q.mean()
        keep = live[..., k, 0]
        return torch.where(keep, q, torch.zeros_like(q)).sum() / keep.sum().clamp_min(1)

    def __call__(self, td) -> torch.Tensor:
        obs = td.get(OBS)
        live = td.get(ACTING_KEY) if self.mask_done_agents else None  # (*B, n, 1) bool
        order = self.order()
        self.last_order = order
        net, params = self._critic()
        with torch.no_grad():
            joint = self.actions(obs).detach().clone()  # batched: every not-yet-updated agent
        losses = []
        with params.to_module(net, preserve_module_state=False):
            q = self.value_fn(net, td)
            for k in order:
                a_k = self.agent_action(obs, k)  # grad through agent k's slice only
                mixed = joint.clone()
                mixed[..., k, :] = a_k
                loss = -self._mean(q(mixed, k), live, k) + action_penalty(a_k, self.penalty)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                clip_gradients(self.loss.actor_params, self.max_grad_norm)
                if self.shared:
                    self.optimizer.step()
                else:
                    self.optimizer.step(agent=k)
                with torch.no_grad():
                    joint[..., k, :] = self.agent_action(obs, k)  # the updated policy's action
                losses.append(loss.detach())
        return torch.stack(losses).mean()


__all__ = ["SequentialActorUpdate", "SlicewiseAdam", "agent_forward"]
