"""TD3's critic and actor losses (Fujimoto et al., 2018), written on TorchRL's public pieces.

:class:`TwinCriticTD3Loss` is a ``torchrl.objectives.LossModule`` whose parameters come from
``LossModule.convert_to_functional`` (the actor with a target copy, ``num_qvalue_nets`` critics
with target copies), so ``SoftUpdate`` updates its targets as it does TorchRL's ``TD3Loss``'s,
and whose TD(0) target is TorchRL's ``TD0Estimator``. It computes what ``TD3Loss`` computes
(``tests/test_trainer.py`` checks the value loss, its gradients and the actor loss against the
stock loss number for number) with two costs removed (docs/trainer.md, profile):

* the actor loss evaluates only the first critic: TD3's actor maximises Q1 alone, and the
  stock ``actor_loss`` runs (and backpropagates through) both twin critics to keep ``[0]``;
* the value loss runs the critic-input builder (``qvalue_network[0]``, which has no
  parameters) once per step outside the ``torch.vmap`` over the twin critics. The stock loss
  expands the tensordict to ``num_qvalue_nets`` copies and vmaps the whole critic, so the
  builder ran on every copy, and the EMFAC builder's top-k and scatter have no batching rule
  (5x slower under vmap).

Only public TorchRL and tensordict API is used (``convert_to_functional``, ``set_keys``,
``loss_mask_key``, ``make_value_estimator`` with an estimator instance, ``vmap_randomness``,
``distance_loss``, ``step_mdp``), so a TorchRL minor release that reorganises ``TD3Loss``'s
internals leaves it working.

>>> import torch
>>> from tensordict import TensorDict
>>> from tensordict.nn import TensorDictModule, TensorDictSequential
>>> from torchrl.data import Bounded
>>> from torchrl.objectives import ValueEstimators
>>> from emfac.modules.critic_inputs import ACTION, CRITIC_INPUT, OBS, LocalObsAction
>>> actor = TensorDictModule(torch.nn.Sequential(torch.nn.Linear(3, 1), torch.nn.Tanh()),
...                          [OBS], [ACTION])
>>> critic = TensorDictSequential(
...     LocalObsAction({"obs_dim": 3, "action_dim": 1}),
...     TensorDictModule(torch.nn.Linear(4, 1), [CRITIC_INPUT], [("defenders", "q")]))
>>> loss = TwinCriticTD3Loss(actor, critic, action_spec=Bounded(-1, 1, (1,)),
...                          policy_noise=0.2, noise_clip=0.5)
>>> loss.set_keys(action=ACTION, state_action_value=("defenders", "q"),
...               reward=("defenders", "reward"), done=("defenders", "done"),
...               terminated=("defenders", "terminated"))
>>> loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
>>> no = torch.zeros(5, 1, dtype=torch.bool)
>>> td = TensorDict({OBS: torch.randn(5, 3), ACTION: torch.rand(5, 1),
...                  "next": {OBS: torch.randn(5, 3), ("defenders", "reward"): torch.randn(5, 1),
...                           ("defenders", "done"): no, ("defenders", "terminated"): no}}, [5])
>>> value, meta = loss.value_loss(td)
>>> actor_loss, _ = loss.actor_loss(td)
>>> value.shape, meta["pred_value"].shape, actor_loss.shape  # two twins
(torch.Size([]), torch.Size([2, 5]), torch.Size([]))
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModuleBase, TensorDictParams
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.envs.utils import step_mdp
from torchrl.objectives import LossModule, ValueEstimators
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value import TD0Estimator

from emfac.modules.critic_inputs import CRITIC_INPUT, CriticInputBuilder


class TwinCriticTD3Loss(LossModule):
    """TD3 with ``num_qvalue_nets`` twin critics, target policy smoothing and Q1 actor loss.

    Args:
        actor_network: writes ``tensor_keys.action`` from its ``in_keys``.
        qvalue_network: a ``TensorDictSequential`` whose first module is a
            :class:`CriticInputBuilder` (no parameters) and whose last writes
            ``tensor_keys.state_action_value``; or any critic module (then it runs whole for
            each twin).
        action_spec: a ``Bounded`` spec (or a ``Composite`` holding one under the action key)
            for the clamp of the smoothed target action.
        policy_noise, noise_clip: the target smoothing's scale and clip, required (the
            recipe's ``algo.policy_noise`` and ``algo.noise_clip`` are the one default).
        num_qvalue_nets, loss_function: TD3's (``TD3Loss``'s names).
        deactivate_vmap: evaluate the twins in a Python loop instead of ``torch.vmap``.
        agent_rows: ``None`` (every agent of every frame enters both losses) or a multiple
            ``R`` of the number of agents ``n``: each loss draws, for every agent, ``R / n``
            distinct frames of the minibatch and runs the critic heads on those rows only
            (:meth:`draw_rows`). The critic-input builder still sees whole frames, so an
            input that reads the other agents (the mean field, the attention) is unchanged.
        live_rows: with ``loss_mask_key`` set and no ``agent_rows``, the critic heads run on
            the rows that the mask keeps (:meth:`live_rows_of`) instead of every row: the
            same losses and gradients, within float rounding, for less work.

    ``set_keys`` takes ``action``, ``state_action_value``, ``reward``, ``done`` and
    ``terminated``; ``loss_mask_key`` (TorchRL's) names a boolean entry whose ``False`` rows
    enter neither loss.
    """

    @dataclass
    class _AcceptedKeys:  # TorchRL's contract for a loss's configurable keys (set_keys)
        action: NestedKey = "action"
        state_action_value: NestedKey = "state_action_value"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"

    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    # the functional parameters convert_to_functional creates (LossModule reads these names)
    actor_network: TensorDictModuleBase
    qvalue_network: TensorDictModuleBase
    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams

    def __init__(self, actor_network: TensorDictModuleBase, qvalue_network, *, action_spec,
                 policy_noise: float, noise_clip: float, num_qvalue_nets: int = 2,
                 loss_function: str = "l2", deactivate_vmap: bool = False,
                 agent_rows: int | None = None, live_rows: bool = False):
        super().__init__()
        self.deactivate_vmap = bool(deactivate_vmap)
        self.agent_rows = None if agent_rows is None else int(agent_rows)
        self.live_rows = bool(live_rows)
        self.convert_to_functional(actor_network, "actor_network", create_target_params=True)
        self.convert_to_functional(qvalue_network, "qvalue_network", num_qvalue_nets,
                                   create_target_params=True)
        self.num_qvalue_nets = int(num_qvalue_nets)
        self.policy_noise, self.noise_clip = float(policy_noise), float(noise_clip)
        self.loss_function = loss_function
        low, high = self._bounds(action_spec)
        self.register_buffer("max_action", high)
        self.register_buffer("min_action", low)
        q = self.qvalue_network
        self.split = hasattr(q, "module") and isinstance(q.module[0], CriticInputBuilder)
        heads = self._heads if self.split else self._whole
        self._twins = torch.vmap(heads, (0, 0), randomness=self.vmap_randomness)

    def _bounds(self, spec) -> tuple[torch.Tensor, torch.Tensor]:
        if isinstance(spec, Composite):
            key = self.tensor_keys.action
            leaf = spec[key]
            container = spec[key[:-1]].shape if isinstance(key, tuple) and len(key) > 1 \
                else spec.shape
            spec = leaf[(0,) * len(container)]
        if not isinstance(spec, Bounded):
            raise TypeError(f"action_spec is not of type Bounded but {type(spec)}")
        return spec.space.low.clone(), spec.space.high.clone()

    def set_keys(self, **kwargs) -> None:
        super().set_keys(**kwargs)
        if self._value_estimator is not None:
            self._set_estimator_keys()

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        """Called by ``set_keys``: the estimator, when it exists, reads the new keys."""

    def _set_estimator_keys(self) -> None:
        k = self.tensor_keys
        self.value_estimator.set_keys(value=k.state_action_value, reward=k.reward, done=k.done,
                                      terminated=k.terminated)

    def make_value_estimator(self, value_type=None, **hyperparams) -> None:
        """TD(0) only (what TD3 uses): ``make_value_estimator(ValueEstimators.TD0, gamma=g)``."""
        if value_type not in (None, ValueEstimators.TD0):
            raise NotImplementedError(f"{type(self).__name__} has a TD(0) target only, "
                                      f"not {value_type}")
        hyperparams.setdefault("differentiable", True)
        super().make_value_estimator(TD0Estimator(value_network=None, **hyperparams))
        self._set_estimator_keys()

    # -- the twin critics -------------------------------------------------------------------
    def _heads(self, td, params):
        """The critic after its input builder, under one twin's ``params``."""
        with params.to_module(self.qvalue_network, preserve_module_state=False):
            for module in self.qvalue_network.module[1:]:
                td = module(td)
            return td

    def _whole(self, td, params):
        with params.to_module(self.qvalue_network, preserve_module_state=False):
            return self.qvalue_network(td)

    def draw_rows(self, td) -> torch.Tensor | None:
        """``(R / n, n)`` frame indices into ``td``'s batch ``(B,)``: column ``j`` holds the
        ``R / n`` distinct frames whose agent-``j`` rows enter the loss (``agent_rows=R``), drawn
        uniformly without replacement; without ``agent_rows``, :meth:`live_rows_of` when
        ``live_rows`` is set, else ``None`` (every row)."""
        if self.agent_rows is None:
            return self.live_rows_of(td) if self.live_rows else None
        n = td.get(self.tensor_keys.action).shape[-2]
        frames = td.batch_size[0]
        per_agent = self.agent_rows // n
        if self.agent_rows % n or not 1 <= per_agent <= frames or td.batch_dims != 1:
            raise ValueError(f"agent_rows={self.agent_rows} is not a multiple of the {n} agents "
                             f"of at most the minibatch's {frames} frames each (batch "
                             f"{tuple(td.batch_size)})")
        return torch.rand(frames, n, device=td.device).argsort(0)[:per_agent]

    def live_rows_of(self, td) -> torch.Tensor | None:
        """``(L, n)`` frame indices into ``td``'s batch ``(B,)``: column ``j`` holds, in
        order, the frames whose agent-``j`` row the mask (``loss_mask_key``) keeps, then
        frames whose row it drops, up to ``L``, the most rows it keeps of any agent. The
        padding is masked in the loss as it was in the full batch, so the loss is the
        every-row loss over fewer rows. ``None`` (every row) without a mask, or when some
        agent is live in every frame. Reads one count back from the device: the rows'
        number depends on the data."""
        mask = self.loss_mask(td)
        if mask is None or td.batch_dims != 1:
            return None
        while mask.ndim > 2 and mask.shape[-1] == 1:
            mask = mask.squeeze(-1)
        live = int(mask.sum(0).max())
        if live == mask.shape[0]:
            return None
        # a stable sort of "dropped" puts every agent's kept frames first, in frame order
        return (~mask).to(torch.uint8).argsort(dim=0, stable=True)[:max(live, 1)]

    def twin_values(self, td, params, rows: torch.Tensor | None = None) -> torch.Tensor:
        """``(num_qvalue_nets, *B, ...)`` state-action values of ``td`` under ``params``;
        with ``rows`` (:meth:`draw_rows`), ``(num_qvalue_nets, R / n, n, ...)``, the values of
        those rows alone (the heads run on them only)."""
        td = td.select(*self.qvalue_network.in_keys, strict=False)
        if self.split:
            td = self.qvalue_network.module[0](td)
            if rows is not None:
                td = agent_rows_of(td, rows, [CRITIC_INPUT])
                rows = None
        fn = self._heads if self.split else self._whole
        key = self.tensor_keys.state_action_value
        if self.deactivate_vmap:
            values = torch.stack([fn(td, params[i]).get(key)
                                  for i in range(self.num_qvalue_nets)])
        else:
            td = td.expand(self.num_qvalue_nets, *td.batch_size)
            values = self._twins(td, params).get(key)
        # a critic without a separate input builder runs whole: its rows are taken after
        return values if rows is None else torch.stack([take_rows(v, rows) for v in values])

    def loss_rows(self, td, rows: torch.Tensor | None):
        """``td``, or with ``rows`` a tensordict of batch ``(R / n, n)`` holding the drawn
        rows of what the TD target and the mask read (reward, done, terminated, the n-step
        count, ``loss_mask_key``)."""
        if rows is None:
            return td
        k = self.tensor_keys
        keys = [("next", *_tuple(key)) for key in (k.reward, k.done, k.terminated)]
        keys += [self.value_estimator.tensor_keys.steps_to_next_obs, self.loss_mask_key]
        return agent_rows_of(td, rows, [key for key in keys if key is not None])

    def loss_mask(self, td) -> torch.Tensor | None:
        """``td``'s ``loss_mask_key`` entry (``True``: the row enters the losses), or None."""
        key = self.loss_mask_key
        return None if key is None else td.get(key, default=None)

    def masked_mean(self, loss: torch.Tensor, td) -> torch.Tensor:
        """The mean of ``loss`` over the rows that ``loss_mask_key`` keeps (all without one)."""
        mask = self.loss_mask(td)
        if mask is None:
            return loss.mean()
        while mask.ndim > loss.ndim and mask.shape[-1] == 1:
            mask = mask.squeeze(-1)
        mask = mask.reshape(mask.shape + (1,) * (loss.ndim - mask.ndim)).expand_as(loss)
        return torch.where(mask, loss, torch.zeros_like(loss)).sum() / mask.sum().clamp_min(1)

    # -- the two losses ---------------------------------------------------------------------
    def value_loss(self, tensordict) -> tuple[torch.Tensor, dict]:
        """Sum over the twins of the ``loss_function`` distance to the smoothed TD(0) target."""
        k = self.tensor_keys
        tensordict = tensordict.clone(False)
        rows = self.draw_rows(tensordict)
        act = tensordict.get(k.action)
        noise = (torch.randn_like(act) * self.policy_noise).clamp(-self.noise_clip,
                                                                  self.noise_clip)
        with torch.no_grad():
            next_td = step_mdp(tensordict).select(*self.actor_network.in_keys, strict=False)
            with self.target_actor_network_params.to_module(self.actor_network,
                                                            preserve_module_state=False):
                next_td = self.actor_network(next_td)
            next_action = (next_td.get(k.action) + noise).clamp(self.min_action,
                                                                 self.max_action)
            next_td.set(k.action, next_action)
            next_q = self.twin_values(next_td, self.target_qvalue_network_params,
                                      rows).squeeze(-1)
        next_target = next_q.min(0)[0]
        current = self.twin_values(tensordict, self.qvalue_network_params, rows).squeeze(-1)
        tensordict = self.loss_rows(tensordict, rows)
        tensordict.set(("next", k.state_action_value), next_target.unsqueeze(-1))
        target = self.value_estimator.value_estimate(tensordict).squeeze(-1)
        loss = distance_loss(current, target.expand_as(current),
                             loss_function=self.loss_function).sum(0)
        meta = {"td_error": (current - target).pow(2), "next_state_value": next_target.detach(),
                "pred_value": current.detach(), "target_value": target.detach()}
        return self.masked_mean(loss, tensordict), meta

    def actor_loss(self, tensordict) -> tuple[torch.Tensor, dict]:
        """``-Q1(s, pi(s))`` with the critic's parameters detached (with ``agent_rows``,
        over the drawn rows; the actor acts in every row, which the critic input may read)."""
        rows = self.draw_rows(tensordict)
        td = tensordict.select(*self.actor_network.in_keys, strict=False)
        with self.actor_network_params.to_module(self.actor_network,
                                                 preserve_module_state=False):
            td = self.actor_network(td)
        td = td.select(*self.qvalue_network.in_keys, strict=False)
        q1 = self.qvalue_network_params.detach()[0]
        if rows is None:
            with q1.to_module(self.qvalue_network, preserve_module_state=False):
                q = self.qvalue_network(td).get(self.tensor_keys.state_action_value)
        elif self.split:
            td = agent_rows_of(self.qvalue_network.module[0](td), rows, [CRITIC_INPUT])
            q = self._heads(td, q1).get(self.tensor_keys.state_action_value)
        else:
            q = take_rows(self._whole(td, q1).get(self.tensor_keys.state_action_value), rows)
        q = q.squeeze(-1)
        return (self.masked_mean(-q, self.loss_rows(tensordict, rows)),
                {"state_action_value_actor": q.detach()})

    def forward(self, tensordict):
        from tensordict import TensorDict

        value, _ = self.value_loss(tensordict)
        actor, _ = self.actor_loss(tensordict)
        return TensorDict({"loss_qvalue": value, "loss_actor": actor}, [])


def _tuple(key) -> tuple:
    return key if isinstance(key, tuple) else (key,)


def take_rows(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """``x[rows[r, j], j]``: ``(B, n, ...)`` -> ``(R / n, n, ...)``, agent ``j``'s entries at
    the frames of column ``j`` of ``rows`` (:meth:`TwinCriticTD3Loss.draw_rows`).

    >>> take_rows(torch.arange(6).reshape(3, 2), torch.tensor([[2, 0]]))
    tensor([[4, 1]])
    """
    return x[rows, torch.arange(rows.shape[-1], device=rows.device)]


def agent_rows_of(td, rows: torch.Tensor, keys):
    """A tensordict of batch ``(R / n, n)`` with the :func:`take_rows` of ``td``'s per-agent
    entries ``keys`` (each ``(B, n, ...)``); absent keys are left out."""
    from tensordict import TensorDict

    out = TensorDict({}, batch_size=rows.shape, device=td.device)
    for key in keys:
        value = td.get(key, default=None)
        if value is not None:
            out.set(key, take_rows(value, rows))
    return out


__all__ = ["TwinCriticTD3Loss", "agent_rows_of", "take_rows"]
