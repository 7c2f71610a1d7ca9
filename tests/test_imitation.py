"""DAgger (recipe dagger_<n>v<n>): the teacher's labels and the student's regression."""
import torch
from perimeter_defense.planner import InterceptPlanner
from test_trainer_common import TINY, game  # noqa: F401

from emfac.losses.imitation import TEACHER_KEY
from emfac.recipes import compose
from emfac.trainer import Trainer


def test_the_teacher_labels_each_collected_step_with_its_own_action():
    tr = Trainer(compose("dagger_3v3", TINY))
    td = tr.env.reset()
    with torch.no_grad():
        out = tr.explore(td.clone())
    expected = InterceptPlanner(tr.env, privileged=True)(td.clone())["defenders", "action"]
    torch.testing.assert_close(out.get(TEACHER_KEY), expected)
    # the student flies its own (noisy) action, not the teacher's
    assert not torch.allclose(out["defenders", "action"], expected, atol=1e-3)


def test_the_student_regresses_on_the_teachers_actions():
    torch.manual_seed(0)
    tr = Trainer(compose("dagger_3v3", TINY + ["env.kwargs.max_steps=200"]))
    with torch.no_grad():
        tr.buffer.extend(tr.env.rollout(48, tr.explore, break_when_any_done=False))
    batch = tr.buffer.sample(128)
    first = tr.learner.loss.actor_loss(batch).item()
    for _ in range(150):
        tr.update()
    assert "critic_opt" not in tr.learner.optimizers and tr.updates == 150
    assert tr.learner.loss.actor_loss(batch).item() < 0.5 * first
