"""HATD3 and HADDPG (Zhong et al., JMLR 2024; HARL): the off-policy update with HARL's
sequential actor step (``sequential.py``) and, in the paper's setting, its one team critic
(``emfac/modules/team_critic.py``, its losses in ``emfac/losses/team.py``).

``algo.actor_update``: ``sequential`` (a fresh random order each round, HARL's default) or
``sequential_fixed`` (0..n-1). ``algo.loss``: ``td3`` / ``ddpg`` (per-agent critics on each
defender's reward, the recipes' default) or ``td3_team`` / ``ddpg_team`` (HARL's team critic).

>>> from emfac.recipes import compose
>>> from emfac.trainer import Trainer
>>> tiny = ["env.num_envs=2", "trainer.batch_size=8", "trainer.progress=false"]
>>> learner = Trainer(compose("hatd3_2v2", tiny)).learner
>>> type(learner).__name__, type(learner.actor_update).__name__
('HALearner', 'SequentialActorUpdate')
"""
from __future__ import annotations

from emfac.learners.base import OffPolicyLearner
from emfac.learners.sequential import SequentialActorUpdate


class HALearner(OffPolicyLearner):
    """HATD3 / HADDPG: ``actor_update`` (the :class:`SequentialActorUpdate`) replaces the
    joint actor step, with its own optimiser (one Adam per agent)."""

    losses = ("td3", "ddpg", "td3_team", "ddpg_team")
    actor_updates = ("sequential", "sequential_fixed")
    agent_rows_losses = ()  # the sequential actor step reads every agent's rows

    def __init__(self, info: dict, cfg, actor):
        super().__init__(info, cfg, actor)
        self.actor_update = SequentialActorUpdate(
            actor, self.loss, info["n_agents"], float(cfg.trainer.actor_lr),
            action_penalty=float(cfg.algo.action_penalty), max_grad_norm=self.max_grad_norm,
            fixed_order=cfg.algo.actor_update == "sequential_fixed",
            mask_done_agents=bool(cfg.algo.mask_done_agents))
        self.actor_opt = self.optimizers["actor_opt"] = self.actor_update.optimizer

    def actor_step(self, td):
        return self.actor_update(td)


__all__ = ["HALearner"]
