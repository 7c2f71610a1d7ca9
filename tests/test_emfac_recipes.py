"""The four EMFAC recipes end to end through the trainer (a few hundred frames each)."""
from __future__ import annotations

import json

import pytest
import torch
from test_trainer_common import TINY, game  # noqa: F401

from emfac.recipes import compose
from emfac.trainer import resume_run, start_run

EMFAC = ["emfac", "emfac_wo_att_s", "emfac_wo_att_a", "emfac_wo_att_as"]
FAST = TINY + ["trainer.total_frames=256", "trainer.num_threads=1"]


@pytest.mark.parametrize("algo", EMFAC)
@pytest.mark.parametrize("n", [2, 5, 10, 50])
def test_recipe_resolves_with_paper_settings(algo, n):
    cfg = compose(f"{algo}_{n}v{n}")
    assert cfg.algo.critic_input == algo and cfg.algo.loss == "td3"
    assert list(cfg.algo.aux_losses) == ["emfac_representation"]
    assert list(cfg.algo.hidden) == [128, 128]
    from emfac.modules.emfac_critic_inputs import emfac_config

    o = emfac_config(cfg)
    assert (o["high_action_dim"], o["attention_rate"]) == (4, 0.3)
    assert o["critic_own_action"] == "raw"  # docs/learning.md; the paper's a_hat_i is one
    from emfac.recipes import paper_overrides  # override away

    paper = emfac_config(compose(f"{algo}_{n}v{n}", list(paper_overrides(algo))))
    assert paper["critic_own_action"] == "high_level"


@pytest.mark.parametrize("n", [2, 5])
@pytest.mark.parametrize("algo", EMFAC)
def test_emfac_recipe_end_to_end(algo, n):
    trainer = start_run(compose(f"{algo}_{n}v{n}", FAST))
    _check_trained(trainer, algo)


def test_paper_own_action_recipe_end_to_end():
    trainer = start_run(compose("emfac_5v5", [*FAST, "algo.emfac.critic_own_action=high_level"]))
    o = trainer.info["obs_dim"]
    assert trainer.learner.critic_input.out_dim == o + 4 + 4
    _check_trained(trainer, "emfac")


def _check_trained(trainer, algo):
    comps = trainer.learner.components
    before = {k: v.clone() for k, v in comps.encoder.state_dict().items()}
    summary = trainer.train()
    on_disk = json.loads((trainer.run_dir / "summary.json").read_text())
    assert on_disk["frames"] == 256 and on_disk["updates"] > 0
    assert 0 <= on_disk["success_rate"] <= 1 and summary["frames"] == 256
    aux = trainer.learner.representation
    builder = trainer.learner.critic_input
    assert builder.components is comps and aux.components is comps  # one shared container
    assert aux.steps == trainer.updates  # one representation step per RL update
    assert aux.train_attention == (algo != "emfac_wo_att_as")
    assert any(not torch.equal(before[k], v) for k, v in comps.encoder.state_dict().items())
    own = {id(p) for p in comps.parameters()}
    assert not own & {id(p) for p in trainer.learner.loss.module.parameters()}


def test_resume_restores_the_representation_modules():
    trainer = start_run(compose("emfac_2v2", FAST + ["run.id=r"]))
    trainer.train()
    ref = {k: v.clone() for k, v in trainer.learner.components.state_dict().items()}
    steps = trainer.learner.representation.steps
    again = resume_run(trainer.run_dir)
    again.load_checkpoint()
    assert again.learner.representation.steps == steps
    for k, v in again.learner.components.state_dict().items():
        assert torch.equal(v, ref[k])


def test_emfac_settings_are_recipe_keys():
    """Every option of ``EMFACOptions`` is a recipe key (``algo.emfac``) whose override
    reaches the modules and the representation schedule."""
    from emfac.modules.emfac_critic_inputs import emfac_config
    from emfac.options import EMFACOptions, defaults

    cfg = compose("emfac_5v5", ["algo.emfac.attention_rate=0.5", "algo.emfac.freeze_after=7"])
    o = emfac_config(cfg)
    assert set(cfg.algo.emfac) == set(defaults(EMFACOptions))
    assert o["attention_rate"] == 0.5 and o["freeze_after"] == 7 and o["high_action_dim"] == 4
    trainer = start_run(compose("emfac_2v2", FAST + ["algo.emfac.freeze_after=3"]))
    trainer.train()
    assert trainer.learner.representation.steps == 3 and trainer.learner.representation.frozen


def test_one_update_scores_each_observation_once():
    """The critic step scores the next and the current observation; the actor step of the
    same update reuses the current one (the learner writes its observation side once)."""
    from emfac.trainer import Trainer

    tr = Trainer(compose("emfac_5v5", FAST))
    with torch.no_grad():
        tr.buffer.extend(tr.env.rollout(8, tr.explore, break_when_any_done=False))
    c, calls = tr.learner.components, []
    scores = c.attention.scores
    c.attention.scores = lambda obs: (calls.append(obs), scores(obs))[1]
    for _ in range(2 * tr.learner.loss.policy_delay):
        calls.clear()
        with_actor = (tr.updates + 1) % tr.learner.loss.policy_delay == 0
        tr.update()
        # 2 in the critic input; the representation step scores the current one with grad
        assert len(calls) == 3, (with_actor, len(calls))


def test_representation_losses_are_logged_until_frozen():
    import csv

    tr = start_run(compose("emfac_2v2", [*FAST, "algo.emfac.freeze_after=10"]))
    tr.train()
    with open(tr.run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    state = [r["loss_state_decoder"] for r in rows]
    assert "loss_reward_decoder" in rows[0]
    assert any(v and float(v) > 0 for v in state)  # logged while training
    assert state[-1] == ""  # frozen after 10 steps: nothing more to log


@pytest.mark.parametrize("algo", ["emfac", "emfac_wo_att_s", "emfac_wo_att_a", "emfac_wo_emf"])
def test_frozen_attention_stored_in_the_replay_gives_the_same_losses(algo):
    """Once f_att is frozen the replay serves its top-k weights per stored frame; the critic
    input, and so the losses, are the same as computing them, and no update scores again."""
    from emfac.modules.attention import WEIGHTS
    from emfac.trainer import Trainer

    tr = Trainer(compose(f"{algo}_5v5", [*FAST, "algo.emfac.freeze_after=0"]))
    with torch.no_grad():
        tr.buffer.extend(tr.env.rollout(8, tr.explore, break_when_any_done=False))
    assert WEIGHTS in tr.buffer.features
    td = tr.buffer.sample()
    assert ("next", *WEIGHTS) in td.keys(True)
    m = tr.learner.loss.module
    torch.manual_seed(0)
    with_stored = m.value_loss(td)[0]
    torch.manual_seed(0)
    computed = m.value_loss(td.exclude(WEIGHTS, ("next", *WEIGHTS)))[0]
    torch.testing.assert_close(with_stored, computed)
    torch.testing.assert_close(m.actor_loss(td)[0],
                               m.actor_loss(td.exclude(WEIGHTS, ("next", *WEIGHTS)))[0])
    feature = tr.buffer.features[WEIGHTS]
    feature.fill(tr.buffer._read, torch.arange(tr.buffer.obs_written))  # every frame stored
    c, calls = tr.learner.components, []
    scores = c.attention.scores
    c.attention.scores = lambda obs: (calls.append(obs), scores(obs))[1]
    for _ in range(3):
        tr.update()
    assert calls == []


def test_attention_is_not_stored_while_training_or_when_disabled():
    from emfac.trainer import Trainer

    assert Trainer(compose("emfac_5v5", FAST)).buffer.features == {}
    assert Trainer(compose("emfac_5v5", [*FAST, "algo.emfac.freeze_after=0",
                                         "algo.emfac.cache_frozen_attention=false"])
                   ).buffer.features == {}
    assert Trainer(compose("emfac_wo_att_as_5v5", [*FAST, "algo.emfac.freeze_after=0"])
                   ).buffer.features == {}  # its critic uses no attention
