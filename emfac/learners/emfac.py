"""EMFAC and its ablations: the TD3 update on EMFAC's critic input, and the representation
modules (E_a, D_s, f_att, D_R) that this learner owns and trains (Algorithm 1).

The learner creates one :class:`EMFACComponents` (``components``, a registered submodule, so
it is saved with the learner), builds the recipe's critic input on it (``algo.critic_input``:
``emfac``, ``emfac_wo_att_s``, ``emfac_wo_att_a``, ``emfac_wo_att_as``, or ``mtmf_attention``
for EMFAC w/o EMF) and trains the representation with its own optimiser after every RL update
on the same minibatch (``representation``, a :class:`RepresentationLoss`, chosen by
``algo.aux_losses``: ``[emfac_representation]`` trains E_a, D_s and the attention when the
critic input uses it; ``[attention_representation]`` trains f_att and D_R only, for the
ablation without the high-level action; ``[]`` trains none). Once frozen, f_att's top-k
weights are a fixed function of a stored observation, so the replay stores them per frame.

>>> from emfac.recipes import compose
>>> from emfac.trainer import Trainer
>>> tiny = ["env.num_envs=2", "trainer.batch_size=8", "trainer.progress=false"]
>>> learner = Trainer(compose("emfac_2v2", tiny)).learner
>>> sorted(name for name, _ in learner.named_children())
['components', 'critic_input', 'loss_module', 'representation']
>>> learner.critic_input.components is learner.components
True
"""
from __future__ import annotations

from emfac.errors import RecipeError
from emfac.learners.base import OffPolicyLearner
from emfac.losses.representation import RepresentationLoss
from emfac.modules.attention import WEIGHTS
from emfac.modules.emfac_critic_inputs import EMFACComponents
from emfac.modules.high_level_action import OBS
from emfac.registry import CRITIC_INPUTS
from emfac.replay import ONE_STEP

# where an n-step replay keeps what the representation reads of the next step
ONE_STEP_KEYS = {"next_obs_key": (ONE_STEP, *OBS), "reward_key": (ONE_STEP, "defenders", "reward")}
# algo.aux_losses entry -> trains the encoder half (E_a, D_s)
REPRESENTATIONS = {"emfac_representation": True, "attention_representation": False}


class EMFACLearner(OffPolicyLearner):
    losses = ("td3", "td3_stock")

    def __init__(self, info: dict, cfg, actor):
        components = EMFACComponents.from_info(info, cfg)
        builder = CRITIC_INPUTS.get_or_raise(cfg.algo.critic_input)(
            info, cfg, components=components)
        super().__init__(info, cfg, actor, builder)
        self.components = components
        self.replay = None
        aux = list(cfg.algo.aux_losses)
        self.representation = self.make_representation(aux[0]) if aux else None
        self.metric_keys = RepresentationLoss.metric_keys if aux else ()
        # the representation models one step of the game, whatever the critic's n-step target
        self.needs_one_step = self.representation is not None and int(cfg.trainer.n_step) > 1
        n = int(info["n_agents"])
        if builder.uses_attention and components.options["cache_frozen_attention"]:
            self.obs_feature_bytes = 4 * n * (n - 1)  # the frozen top-k weights (WEIGHTS)

    def check_aux_losses(self, cfg) -> None:
        aux = list(cfg.algo.aux_losses)
        if len(aux) > 1 or not set(aux) <= set(REPRESENTATIONS):
            raise RecipeError(f"recipe {cfg.recipe!r}: algo.aux_losses={aux}; the "
                              f"{cfg.algo.name} learner takes [] or one of "
                              f"{', '.join(REPRESENTATIONS)}")

    def make_representation(self, name: str) -> RepresentationLoss:
        comps, o = self.components, self.components.options
        encoder = REPRESENTATIONS[name]
        return RepresentationLoss(
            comps, lr=float(o["lr"]), freeze_after=o["freeze_after"], every=int(o["every"]),
            train_encoder=encoder,
            train_attention=self.critic_input.uses_attention or not encoder,
            huber_delta=float(o["huber_delta"]),
            on_freeze=self.store_frozen_attention,
            **(ONE_STEP_KEYS if int(self.cfg.trainer.n_step) > 1 else {}))

    def store_frozen_attention(self) -> None:
        comps = self.components
        if (self.replay is not None and self.critic_input.uses_attention
                and comps.options["cache_frozen_attention"]):
            self.replay.add_obs_feature(WEIGHTS, lambda f: comps.topk_weights(f.get(OBS)))

    def attach_replay(self, replay) -> None:
        self.replay = replay
        if self.representation is not None and self.representation.frozen:
            self.store_frozen_attention()

    def update(self, td) -> dict:
        out = super().update(td)
        if self.representation is not None:
            out.update(self.representation(td))
        return out


__all__ = ["REPRESENTATIONS", "EMFACLearner"]
