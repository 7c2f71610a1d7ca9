"""emfac.diagnostics: the Monte-Carlo returns and the statistics it reports."""
from __future__ import annotations

import torch
from test_trainer_common import TINY, game  # noqa: F401

from emfac.diagnostics import discounted_returns, rollout_stats
from emfac.recipes import compose
from emfac.trainer import Trainer

torch.set_num_threads(1)


def test_discounted_returns_by_hand():
    # one agent, 4 steps, done after step 2 (index 2): G_2 = r_2, G_1 = r_1 + g r_2, ...
    r = torch.tensor([1.0, 2.0, 3.0, 10.0]).view(4, 1)
    d = torch.tensor([False, False, True, False]).view(4, 1)
    g = 0.5
    want = torch.tensor([1 + g * (2 + g * 3), 2 + g * 3, 3.0, 10.0]).view(4, 1)
    torch.testing.assert_close(discounted_returns(r, d, g), want)


def test_rollout_stats_of_a_learner_and_of_the_script():
    torch.manual_seed(0)
    trainer = Trainer(compose("itd3_2v2", TINY + ["trainer.num_threads=1"]))
    out = rollout_stats(trainer, games=4, head=10)
    assert out["games"] == 4 and out["defender_steps"] > 0
    assert -1 <= out["q_mc_corr"] <= 1 and out["q_rmse"] >= abs(out["q_bias"])
    shares = [v for k, v in out.items() if k.endswith("_saturated")]
    assert shares and all(0 <= x <= 1 for pair in shares for x in pair)
    script = Trainer(compose("rule_based_2v2", TINY + ["trainer.num_threads=1"]))
    assert "q_mean" not in rollout_stats(script, games=4, head=10)
