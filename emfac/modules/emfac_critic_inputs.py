"""EMFAC critic-input builders and the per-run container of the representation modules.

One :class:`EMFACComponents` is created per run by the EMFAC learner
(``emfac/learners/emfac.py``), which owns it (a registered submodule, saved with the learner),
and is read by

* the critic-input builder (``CRITIC_INPUTS["emfac"]`` and its ablations), which *reads* E_a and f_att
  without registering their parameters (so ``TD3Loss`` does not copy them into the critic's
  functional parameters, and the critic optimiser never sees them), and
* the representation loss (``emfac/losses/representation.py``), which *trains* E_a, D_s,
  f_att and D_R with its own optimiser and freezes them after ``freeze_after`` updates.

Every builder writes ``("defenders", "critic_input")`` = ``[s_i or s_hat_i, own, ma_i]`` of
shape ``(*B, n, obs_dim + d + h)`` (h = ``high_action_dim``, d = 2), where ``own`` is the raw
own action a_i (``critic_own_action: raw``, the default) or the paper's a_hat_i
(``high_level``, then ``obs_dim + 2 h``; docs/learning.md measures both); ``critic_mean_action:
none`` leaves ma_i out:

| name              | observation part          | mean high-level action          |
|-------------------|---------------------------|---------------------------------|
| `emfac`           | s_hat_i (top-k weighted)  | sum_j w'_ij a_hat_j (top-k)     |
| `emfac_wo_att_s`  | s_i (full observation)    | sum_j w'_ij a_hat_j (top-k)     |
| `emfac_wo_att_a`  | s_hat_i (top-k weighted)  | (1/N_i) sum_{j in N(i)} a_hat_j |
| `emfac_wo_att_as` | s_i (full observation)    | (1/N_i) sum_{j in N(i)} a_hat_j |

The builders read ``("defenders", "observation")`` and ``("defenders", "action")`` (the
joint action, ``(*B, n, 2)``); the dynamics type is read back from the observation (index 8 =
type / 15), so the next-step call inside ``TD3Loss`` (next observation, target actor's
action) needs nothing the replay buffer does not store. Once f_att is frozen the replay also
serves its top-k weights per stored frame under ``("defenders", "attention_weights")``
(``cache_frozen_attention``); a builder that finds them there uses them instead of scoring.

Gradients: f_att runs under ``no_grad``. E_a runs with *detached parameters*: the critic's
loss never reaches E_a's weights; with the ``high_level`` slot the actor's loss still
differentiates through a_hat_i = E_a(pi_i(o_i), type_i) (detaching E_a's *output* would cut
the policy gradient).
With ``detach_mean_action`` (default), ma_i carries no gradient to the neighbours' actors.
"""
from __future__ import annotations

import sys
from functools import partial

import torch
from omegaconf import OmegaConf
from torch import nn

from emfac.errors import RecipeError
from emfac.modules.attention import (
    WEIGHTS,
    AgentAttention,
    RewardDecoder,
    topk_softmax,
)
from emfac.modules.borrowed import Borrowed
from emfac.modules.critic_inputs import ACTION, OBS, CriticInputBuilder
from emfac.modules.high_level_action import (
    FAR_DISTANCE,
    HighLevelActionEncoder,
    Neighbourhood,
    StateDecoder,
    env_far_distance,
    others_index,
    types_from_obs,
)
from emfac.modules.pair_scores import compiler_available
from emfac.options import EMFACOptions, merged_options


def emfac_config(cfg) -> dict:
    """:class:`emfac.options.EMFACOptions`' defaults updated with ``cfg.algo.emfac`` (when
    ``cfg`` has that section)."""
    sec = None
    if cfg is not None:
        sec = OmegaConf.select(cfg, "algo.emfac", default=None) if OmegaConf.is_config(cfg) \
            else (cfg.get("algo", {}).get("emfac") if isinstance(cfg, dict) else None)
    if OmegaConf.is_config(sec):
        sec = OmegaConf.to_container(sec, resolve=True)
    return merged_options(EMFACOptions, sec)


def _choice(options: dict, key: str, choices: tuple[str, ...]) -> str:
    """``options[key]``, refused unless it is one of ``choices``."""
    if options[key] not in choices:
        raise ValueError(f"algo.emfac.{key} must be {' or '.join(choices)}, "
                         f"not {options[key]!r}")
    return options[key]


class EMFACComponents(nn.Module):
    """E_a, D_s, f_att, D_R and the neighbourhood of one run (shared by builder and loss)."""

    def __init__(self, n_agents: int, obs_dim: int, action_dim: int = 2, layout: dict | None = None,
                 far_distance: float = FAR_DISTANCE, **options):
        super().__init__()
        self.options = o = merged_options(EMFACOptions, options)
        self.n_agents, self.obs_dim, self.action_dim = n_agents, obs_dim, action_dim
        h = self.high_action_dim = int(o["high_action_dim"])
        self.neighbourhood = Neighbourhood(n_agents, layout, radius=o["neighbour_radius"],
                                           far_distance=far_distance)
        self.encoder = HighLevelActionEncoder(action_dim, h, hidden=o["encoder_hidden"],
                                              type_encoding=o["type_encoding"])
        self.state_decoder = StateDecoder(obs_dim, h, o["decoder_hidden"],
                                          own_action_dim=h if o["decoder_own_action"] else 0)
        # fused: the pairs' work in fewer, larger kernels (the same sums in another order)
        self.fused_pairs = _choice(o, "pair_kernels", ("eager", "fused")) == "fused"
        if self.fused_pairs and not compiler_available():
            print("emfac: note: algo.emfac.pair_kernels=fused needs a C++ compiler (g++ or "
                  "clang++) for torch.compile; none found, running the pairs eager",
                  file=sys.stderr)
            self.fused_pairs = False
        self.attention = AgentAttention(self.neighbourhood, obs_dim, o["attention_hidden"],
                                        compiled=self.fused_pairs)
        self.reward_decoder = RewardDecoder(obs_dim, action_dim, o["decoder_hidden"])
        self.raw_own_action = _choice(o, "critic_own_action", ("raw", "high_level")) == "raw"
        self.mean_action = _choice(o, "critic_mean_action", ("embedded", "none")) == "embedded"
        self._others = others_index(n_agents)

    @classmethod
    def from_info(cls, info: dict, cfg=None) -> EMFACComponents:
        o = emfac_config(cfg)
        return cls(info["n_agents"], info["obs_dim"], info["action_dim"], info.get("obs_layout"),
                   env_far_distance(info), **o)

    @property
    def layout(self) -> dict:
        return self.neighbourhood.layout

    def types(self, obs: torch.Tensor) -> torch.Tensor:
        return types_from_obs(obs, self.layout)

    @torch.no_grad()
    def topk_weights(self, obs: torch.Tensor) -> torch.Tensor:
        """w'_i ``(*B, n, n-1)`` for the critic: f_att's scores, top-k, softmax (no grad)."""
        return topk_softmax(self.attention.scores(obs), float(self.options["attention_rate"]),
                            self.neighbourhood.mask(obs), int(self.options["min_keep"]))

    def observation_side(self, obs: torch.Tensor, weighted_obs: bool, weighted_mean: bool,
                         weights: torch.Tensor | None = None
                         ) -> tuple[torch.Tensor, torch.Tensor]:
        """The part of the critic input that depends on the observation alone (no grad):
        ``s`` ``(*B, n, o)`` (s_hat_i or s_i) and the mixing matrix ``mix`` ``(*B, n, n)``
        with ``ma = mix @ a_hat`` (row i: the top-k weights w'_ij, or 1/N_i on the
        neighbours; 0 on the diagonal).

        ``weights``: the top-k weights of ``obs`` when the caller has them (the replay's
        stored ones once f_att is frozen); ``None`` computes them.
        """
        with torch.no_grad():
            o = self.options
            mask = self.neighbourhood.mask(obs)
            w = None
            if weighted_obs or weighted_mean:
                w = weights if weights is not None else self.topk_weights(obs)
            s = self.neighbourhood.weight_observation(obs, w) if weighted_obs else obs
            count = mask.sum(-1, keepdim=True).clamp(min=1).to(obs.dtype)
            if weighted_mean:
                row = w / count if o["divide_by_count"] else w
            else:
                row = mask.to(obs.dtype) / count
            mix = row.new_zeros(*row.shape[:-1], self.n_agents)
            idx = self._others.to(row.device).expand(*row.shape)
            mix.scatter_(-1, idx, row)
        return s, mix

    def critic_input(self, obs: torch.Tensor, action: torch.Tensor, weighted_obs: bool,
                     weighted_mean: bool, weights: torch.Tensor | None = None,
                     side: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """``side``: :meth:`observation_side` of ``obs`` when the caller has computed it."""
        s, mix = side if side is not None else self.observation_side(
            obs, weighted_obs, weighted_mean, weights)
        types, detach = self.types(obs), self.options["detach_mean_action"]
        # E_a runs only for the slots that read it; with the raw own action and a detached
        # mean it needs no graph
        a_hat = None if self.raw_own_action else self.encoder.encode_detached(action, types)
        own = action if a_hat is None else a_hat  # (*B, n, d) or (*B, n, h)
        if not self.mean_action:
            return torch.cat([s, own], -1)
        if a_hat is None:
            a_hat = self.encoder.encode_detached(action.detach() if detach else action, types)
        src = a_hat.detach() if detach else a_hat
        return torch.cat([s, own, mix @ src], -1)

    @property
    def own_action_dim(self) -> int:
        """Width of the own-action slot of the critic input: d (raw) or h (a_hat_i)."""
        return self.action_dim if self.raw_own_action else self.high_action_dim


class EMFACCriticInput(CriticInputBuilder):
    """[s_i or s_hat_i, a_i or a_hat_i, ma_i] for the per-agent critic MLP; out_dim =
    obs_dim + d + h with the raw own action, obs_dim + 2 h with a_hat_i (``critic_own_action``),
    without the last h with ``critic_mean_action: none``.

    Holds the shared :class:`EMFACComponents` as :class:`emfac.modules.borrowed.Borrowed`: its
    parameters are not part of the critic.
    """

    def __init__(self, components: EMFACComponents, weighted_obs: bool, weighted_mean: bool):
        super().__init__()
        # optional: WEIGHTS, which the replay provides once f_att is frozen (add_obs_feature),
        # and the observation side, which the EMFAC learner computes once per update
        self.in_keys = [OBS, ACTION] + ([WEIGHTS] if (weighted_obs or weighted_mean) else []) \
            + [OBS_SIDE, OBS_MIX]
        self._components = Borrowed(components)
        self.weighted_obs, self.weighted_mean = weighted_obs, weighted_mean
        mean_dim = components.high_action_dim if components.mean_action else 0
        self.out_dim = components.obs_dim + components.own_action_dim + mean_dim
        self.uses_attention = bool(weighted_obs or weighted_mean)

    @property
    def components(self) -> EMFACComponents:
        return self._components.module

    def prepare(self, td) -> None:
        """Write the observation side of ``td``'s observation and of its next observation into
        it (``OBS_SIDE``, ``OBS_MIX``, at the root and under ``"next"``): the critic step and
        the actor step of one update, which read the same sampled observations, then build
        their inputs from them instead of each computing them. Both are written because the
        next-step tensordict of the TD target keeps the root entries that ``"next"`` lacks."""
        for prefix in ((), ("next",)):
            s, mix = self.components.observation_side(
                td.get((*prefix, *OBS)), self.weighted_obs, self.weighted_mean,
                td.get((*prefix, *WEIGHTS), None))
            td.set((*prefix, *OBS_SIDE), s)
            td.set((*prefix, *OBS_MIX), mix)

    def build(self, td):
        side = td.get(OBS_SIDE, None)
        return self.components.critic_input(
            td.get(OBS), td.get(ACTION), self.weighted_obs, self.weighted_mean,
            td.get(WEIGHTS, None), None if side is None else (side, td.get(OBS_MIX)))


# the observation side of the critic input (EMFACComponents.observation_side), when computed
OBS_SIDE = ("defenders", "critic_observation")
OBS_MIX = ("defenders", "critic_mix")

VARIANTS = {
    "emfac": (True, True),
    "emfac_wo_att_s": (False, True),
    "emfac_wo_att_a": (True, False),
    "emfac_wo_att_as": (False, False),
}


def require_components(name: str, components):
    if components is None:
        raise RecipeError(f"critic input {name!r} reads EMFAC's representation modules, which "
                          f"the EMFAC learners own: use it with algo.name emfac or one of its "
                          f"ablations (emfac.registry.LEARNERS)")
    return components


def make_builder(name: str, info: dict, cfg=None, components=None) -> EMFACCriticInput:
    """The EMFAC critic input ``name`` on the learner's ``components``."""
    ws, wa = VARIANTS[name]
    return EMFACCriticInput(require_components(name, components), ws, wa)


# the CRITIC_INPUTS factories (emfac.registry): (info, cfg, components) -> builder
emfac_input = partial(make_builder, "emfac")
emfac_wo_att_s_input = partial(make_builder, "emfac_wo_att_s")
emfac_wo_att_a_input = partial(make_builder, "emfac_wo_att_a")
emfac_wo_att_as_input = partial(make_builder, "emfac_wo_att_as")

__all__ = [
    "OBS_MIX",
    "OBS_SIDE",
    "VARIANTS",
    "EMFACComponents",
    "EMFACCriticInput",
    "emfac_config",
    "make_builder",
    "require_components",
]
