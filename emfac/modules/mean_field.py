"""Multi-type mean-field critic inputs: MTMFAC (Subramanian et al., 2020) and EMFAC w/o EMF.

Types are the environment's 16 dynamics types, read back from the observation (index 8 =
type / 15, :func:`emfac.modules.high_level_action.types_from_obs`), so the next-step call inside
``TD3Loss`` needs nothing the replay buffer does not store. The "other defenders" of agent i are
its live neighbours (:class:`Neighbourhood`, as in EMFAC: a spent defender, observed at the far
distance, is in no mean).

| name              | writes ``("defenders","critic_input")`` (``*B, n, o + d + T (d + 1)``)              |
|-------------------|--------------------------------------------------------------------------------------|
| ``mtmf``          | ``[o_i, a_i, (ma_i^t, 1[N_i^t > 0]) for t in 0..T-1]``, ``ma_i^t`` the mean action of   |
|                   | the other live defenders of type t (0 and flag 0 for a type with none)                |
| ``mtmf_attention``| ``[s_hat_i, a_i, (ma_i^t(w), W_i^t) for t]``: EMFAC's top-k attention ``w'_ij`` weights |
|                   | the observation (as in EMFAC) and each type's mean: ``ma_i^t(w) = sum_{j in t} w'_ij   |
|                   | a_j / W_i^t``, ``W_i^t = sum_{j in t} w'_ij`` (0 when no kept member of type t)      |

``T = 16``, ``d = 2``: ``o + 50`` inputs. The derivation is in docs/algorithms.md.
The mean actions are built from *detached* actions by default (``detach_mean_action``): Q_i gives
no gradient to the other agents' actors (mean-field AC: each actor follows its own Q with the
others' mean action given).

For ``mtmf_attention`` the EMFAC learner's ``attention_representation`` trains f_att and D_R
only (Eq. L2 of EMFAC); the high-level action encoder is not used there.
"""
from __future__ import annotations

import torch
from omegaconf import OmegaConf

from emfac.modules.attention import WEIGHTS
from emfac.modules.borrowed import Borrowed
from emfac.modules.critic_inputs import ACTION, OBS, CriticInputBuilder
from emfac.modules.high_level_action import (
    FAR_DISTANCE,
    N_TYPES,
    Neighbourhood,
    env_far_distance,
    gather_others,
    types_from_obs,
)
from emfac.options import MeanFieldOptions, merged_options


def mean_field_config(cfg) -> dict:
    sec = OmegaConf.select(cfg, "algo.mean_field", default=None) if OmegaConf.is_config(cfg) \
        else None
    out = merged_options(MeanFieldOptions,
                         OmegaConf.to_container(sec, resolve=True) if sec is not None else None)
    # the observation holds type / (N_TYPES - 1): another count would read the types wrongly
    if out["n_types"] != N_TYPES:
        raise ValueError(f"algo.mean_field.n_types must be the game's N_TYPES ({N_TYPES}), "
                         f"got {out['n_types']!r}")
    return out


def type_mean_actions(action: torch.Tensor, types: torch.Tensor,
                      mask: torch.Tensor | None = None, n_types: int = N_TYPES,
                      weights: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-type mean action of the *other* agents, for every agent, no loop over agents.

    Args:
        action: ``(*B, n, d)``; types: ``(*B, n)`` long in ``0..n_types-1``.
        mask: ``(*B, n, n-1)`` bool, other ``k`` (observation block order) is a neighbour of
            ``i``; ``None``: every other agent.
        weights: ``(*B, n, n-1)`` optional nonnegative weights (attention); ``None``: 1 each.

    Returns:
        ``mean`` ``(*B, n, T, d)``: ``sum_{j in t} w_ij a_j / W_i^t``, 0 where ``W_i^t = 0``;
        ``mass`` ``(*B, n, T)``: ``W_i^t = sum_{j in t} w_ij`` (with no weights: the count
        ``N_i^t`` of other members of type t).
    """
    n, d = action.shape[-2], action.shape[-1]
    batch = action.shape[:-2]
    a_o = gather_others(action, n)  # (*B, n, n-1, d)
    t_o = gather_others(types.unsqueeze(-1), n).squeeze(-1)  # (*B, n, n-1)
    w = torch.ones(t_o.shape, dtype=action.dtype, device=action.device) if weights is None \
        else weights.to(action.dtype)
    if mask is not None:
        w = w * mask.to(action.dtype)
    num = torch.zeros(*batch, n, n_types, d, dtype=action.dtype, device=action.device)
    num = num.scatter_add(-2, t_o.unsqueeze(-1).expand(*t_o.shape, d), a_o * w.unsqueeze(-1))
    mass = torch.zeros(*batch, n, n_types, dtype=action.dtype, device=action.device)
    mass = mass.scatter_add(-1, t_o, w)
    safe = torch.where(mass > 0, mass, torch.ones_like(mass))
    return num / safe.unsqueeze(-1), mass


class MultiTypeMeanFieldInput(CriticInputBuilder):
    """MTMFAC: ``[o_i, a_i, (ma_i^t, presence_i^t)_t]``, ``out_dim = o + d + T (d + 1)``."""

    def __init__(self, n_agents: int, obs_dim: int, action_dim: int = 2,
                 layout: dict | None = None, far_distance: float = FAR_DISTANCE,
                 n_types: int = N_TYPES, detach_mean_action: bool = True,
                 neighbour_radius: float | None = None):
        super().__init__()
        self.in_keys = [OBS, ACTION]
        self.n_types, self.detach = int(n_types), bool(detach_mean_action)
        self.neighbourhood = Neighbourhood(n_agents, layout, radius=neighbour_radius,
                                           far_distance=far_distance)
        self.out_dim = obs_dim + action_dim + self.n_types * (action_dim + 1)

    @classmethod
    def from_info(cls, info: dict, cfg=None):
        o = mean_field_config(cfg)
        return cls(info["n_agents"], info["obs_dim"], info["action_dim"], info.get("obs_layout"),
                   env_far_distance(info), o["n_types"], o["detach_mean_action"],
                   o["neighbour_radius"])

    def types(self, obs):
        return types_from_obs(obs, self.neighbourhood.layout, self.n_types)

    def mean_field(self, obs, action):
        """``(*B, n, T (d + 1))``: per type, the mean action and the presence flag."""
        src = action.detach() if self.detach else action
        mean, count = type_mean_actions(src, self.types(obs), self.neighbourhood.mask(obs),
                                        self.n_types)
        flag = (count > 0).to(action.dtype).unsqueeze(-1)
        return torch.cat([mean, flag], -1).flatten(-2)

    def build(self, td):
        obs, action = td.get(OBS), td.get(ACTION)
        return torch.cat([obs, action, self.mean_field(obs, action)], -1)


class AttentionMultiTypeMeanFieldInput(CriticInputBuilder):
    """EMFAC w/o EMF: ``[s_hat_i, a_i, (ma_i^t(w), W_i^t)_t]`` with EMFAC's top-k attention.

    Holds the EMFAC learner's :class:`EMFACComponents` as ``Borrowed`` (its f_att is trained by
    the learner's representation loss, never by the critic) and runs f_att without grad,
    exactly as EMFAC's builders do. Once f_att is frozen the replay stores its top-k weights
    per frame (``WEIGHTS``, the learner's ``cache_frozen_attention``), and the builder reads
    them instead of scoring the n (n - 1) pairs again.
    """

    def __init__(self, components, n_types: int = N_TYPES, detach_mean_action: bool = True):
        super().__init__()
        self.in_keys = [OBS, ACTION, WEIGHTS]  # WEIGHTS: only once the replay stores them
        self._components = Borrowed(components)
        self.n_types, self.detach = int(n_types), bool(detach_mean_action)
        a = components.action_dim
        self.out_dim = components.obs_dim + a + self.n_types * (a + 1)
        self.uses_attention = True

    @property
    def components(self):
        return self._components.module

    def build(self, td):
        c = self.components
        obs, action = td.get(OBS), td.get(ACTION)
        w = td.get(WEIGHTS, None)  # (*B, n, n-1), no grad, 0 outside the kept neighbours
        if w is None:
            w = c.topk_weights(obs)
        s_hat = c.neighbourhood.weight_observation(obs, w)
        src = action.detach() if self.detach else action
        mean, mass = type_mean_actions(src, types_from_obs(obs, c.layout, self.n_types),
                                       c.neighbourhood.mask(obs), self.n_types, weights=w)
        block = torch.cat([mean, mass.unsqueeze(-1)], -1).flatten(-2)
        return torch.cat([s_hat, action, block], -1)


def make_attention_builder(info: dict, cfg=None, components=None
                           ) -> AttentionMultiTypeMeanFieldInput:
    """``CRITIC_INPUTS["mtmf_attention"]``: built by the EMFAC learner on its ``components``."""
    from emfac.modules.emfac_critic_inputs import require_components

    o = mean_field_config(cfg)
    return AttentionMultiTypeMeanFieldInput(require_components("mtmf_attention", components),
                                            o["n_types"], o["detach_mean_action"])


def make_mean_field_builder(info: dict, cfg=None) -> MultiTypeMeanFieldInput:
    return MultiTypeMeanFieldInput.from_info(info, cfg)


__all__ = [
    "AttentionMultiTypeMeanFieldInput", "MultiTypeMeanFieldInput",
    "mean_field_config", "type_mean_actions",
]
