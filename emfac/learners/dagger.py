"""DAgger (beyond the paper): the student actor regressed on a scripted teacher's actions
(``emfac/losses/imitation.py``); no critic and no reward in its update.

The learner's ``labeler`` writes the teacher's action on every collected step (the trainer
runs it before the actor acts) and ``replay_keys`` makes the replay keep it.

>>> from emfac.recipes import compose
>>> from emfac.trainer import Trainer
>>> tiny = ["env.num_envs=2", "trainer.batch_size=8", "trainer.progress=false"]
>>> learner = Trainer(compose("dagger_2v2", tiny)).learner
>>> type(learner).__name__, learner.replay_keys
('DAggerLearner', (('defenders', 'teacher_action'),))
"""
from __future__ import annotations

from emfac.learners.base import Learner, check_choice, gradient_step, make_loss, make_optimizer


class DAggerLearner(Learner):
    def __init__(self, info: dict, cfg, actor):
        super().__init__(info, cfg)
        check_choice(cfg, "loss", ("imitation",))
        self.max_grad_norm = cfg.trainer.max_grad_norm
        self.loss = make_loss(cfg, actor, None, info["action_spec"])
        self.loss_module = self.loss.module
        self.labeler, self.replay_keys = self.loss.labeler, self.loss.replay_keys
        self.actor_opt = make_optimizer(self.loss.actor_params, cfg.trainer.actor_lr)
        self.optimizers = {"actor_opt": self.actor_opt}

    def update(self, td) -> dict:
        self.updates += 1
        return {"loss_actor": gradient_step(self.loss.actor_loss(td), self.actor_opt,
                                            self.loss.actor_params, self.max_grad_norm)}


__all__ = ["DAggerLearner"]
