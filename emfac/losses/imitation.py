"""DAgger: an actor that reads only the observation, taught by a scripted teacher.

Recipe ``dagger_<n>v<n>`` (beyond the paper, never part of its algorithms). The student flies
(with the recipe's exploration noise) and every state it visits is labelled, at collection,
with the action of the teacher (``algo.teacher``, an ``emfac.registry.ACTORS`` entry: the
privileged planner by default); the replay aggregates the labelled states and each update
regresses the student's action on the teacher's (mean squared error, the done defenders'
rows masked). This is DAgger with the mixing weight beta = 0 from the start (Ross et al.,
2011): the student's own mistakes are what it is taught on.

The teacher reads what it reads (the simulator's state when privileged); the student reads
the observation alone, so its score is what a feed-forward actor on this observation can
reach when it is shown good actions: the second upper line, under the privileged planner's.

>>> from emfac.recipes import compose
>>> from emfac.trainer import Trainer
>>> tiny = ["env.num_envs=2", "trainer.frames_per_batch=16", "trainer.learning_starts=16",
...         "trainer.batch_size=8", "trainer.updates_per_batch=2", "trainer.total_frames=32",
...         "trainer.progress=false"]
>>> trainer = Trainer(compose("dagger_2v2", tiny))
>>> with torch.no_grad():  # as the collector runs it
...     td = trainer.env.rollout(8, trainer.explore, break_when_any_done=False)
>>> td["defenders", "teacher_action"].shape
torch.Size([2, 8, 2, 2])
>>> trainer.buffer.extend(td)
>>> sorted(trainer.update(trainer.buffer.sample()))
['loss_actor']
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from emfac.replay import ACTING_KEY

from . import OffPolicyLoss

TEACHER_KEY = ("defenders", "teacher_action")
ACTION_KEY = ("defenders", "action")


class TeacherLabel(TensorDictModuleBase):
    """Writes the teacher's action for the step under ``TEACHER_KEY`` (the action the
    student then takes is its own)."""

    def __init__(self, teacher):
        super().__init__()
        self.teacher = teacher
        self.in_keys = list(teacher.in_keys)
        self.out_keys = [TEACHER_KEY]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shown = self.teacher(tensordict.select(*self.in_keys, strict=False))
        tensordict.set(TEACHER_KEY, shown.get(ACTION_KEY))
        return tensordict


class ImitationLoss(torch.nn.Module):
    """Mean squared error between the student's deterministic action and the teacher's,
    ``(batch, n, 2)``, over the rows of defenders that were live (``ACTING_KEY``) when
    ``mask`` is on."""

    def __init__(self, actor, mask: bool):
        super().__init__()
        self.actor = actor
        self.mask = mask

    def forward(self, td: TensorDictBase) -> torch.Tensor:
        out = self.actor(td.select(*self.actor.in_keys, strict=False).clone(False))
        err = (out.get(ACTION_KEY) - td.get(TEACHER_KEY)).pow(2).mean(-1)
        if not self.mask:
            return err.mean()
        live = td.get(ACTING_KEY).squeeze(-1)
        return torch.where(live, err, torch.zeros_like(err)).sum() / live.sum().clamp_min(1)


def imitation_loss(actor, qvalue, action_spec, cfg) -> OffPolicyLoss:
    """The ``imitation`` entry of ``emfac.registry.LOSSES`` (``qvalue`` is not used)."""
    from emfac.envs import env_info, make_env
    from emfac.registry import ACTORS

    # the teacher reads only the game's constants and layout from its environment
    teacher = ACTORS.get_or_raise(cfg.algo.teacher)(env_info(make_env(cfg, 1, seed=0)), cfg)
    module = ImitationLoss(actor, mask=bool(cfg.algo.mask_done_agents))
    return OffPolicyLoss(
        module=module, value_loss=None, actor_loss=module,
        actor_params=list(actor.parameters()), critic_params=[], policy_delay=1,
        labeler=TeacherLabel(teacher), replay_keys=(TEACHER_KEY,),
    )
