"""emfac.diagnostics: the Monte-Carlo returns and the statistics it reports."""
from __future__ import annotations

import torch
from test_trainer_common import TINY, game  # noqa: F401

from emfac.diagnostics import collision_stats, discounted_returns, encoder_stats, rollout_stats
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
    scripted = rollout_stats(script, games=4, head=10)
    assert "q_mean" not in scripted and 0 <= scripted["collision_rate"] <= 1


def test_collision_stats_by_hand():
    """Defender (0, 0) collides at decisions 0, 1 and 4 (runs of 2 and 1), defender (1, 1) at
    2-5 (a run of 4); a collided step of a defender that is not live does not count."""
    c = torch.zeros(6, 2, 2, dtype=torch.bool)
    c[[0, 1, 4], 0, 0] = True
    c[2:6, 1, 1] = True
    live = torch.ones_like(c)
    out = collision_stats(c, live)
    assert out["collision_rate"] == 7 / 24 and out["collision_games"] == 2
    assert out["collision_spawn_share"] == round(6 / 7, 3)  # decisions 0-4
    assert out["collision_run_median"] == 2 and out["collision_run_max"] == 4
    live[5, 1, 1] = False
    out = collision_stats(c & live, live)
    assert out["collision_run_max"] == 3 and out["collision_rate"] == 6 / 23
    assert collision_stats(torch.zeros_like(c), live) == {"collision_rate": 0.0,
                                                          "collision_games": 0}


def _affine_encoder(w_action: torch.Tensor):
    """An E_a with no hidden layer: a_hat = W_a a + W_t onehot(type) + b."""
    from emfac.modules.high_level_action import HighLevelActionEncoder

    enc = HighLevelActionEncoder(2, w_action.shape[0], n_types=3, hidden=())
    with torch.no_grad():
        enc.net[0].weight[:, :2] = w_action
    return enc


def test_encoder_stats_of_an_affine_encoder_match_its_weights():
    torch.manual_seed(0)
    w = torch.tensor([[2.0, 0.0], [0.0, 0.5], [1.0, 1.0], [0.0, 0.0]])
    a, t = torch.rand(300, 2) * 2 - 1, torch.randint(0, 3, (300,))
    out = encoder_stats(_affine_encoder(w), a, t)
    sv = torch.linalg.svdvals(w.double())  # the Jacobian is W_a everywhere
    assert abs(out["encoder_sv1_median"] - sv[0].item()) < 1e-5
    assert abs(out["encoder_sv2_median"] - sv[1].item()) < 1e-5
    assert abs(out["encoder_sv2_p05"] - sv[1].item()) < 1e-5
    assert out["encoder_action_r2"] > 1 - 1e-6


def test_encoder_stats_see_an_encoder_blind_to_one_direction():
    torch.manual_seed(0)
    w = torch.tensor([[1.0, 0.0], [3.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])  # ignores pitch
    a, t = torch.rand(300, 2) * 2 - 1, torch.randint(0, 3, (300,))
    out = encoder_stats(_affine_encoder(w), a, t)
    assert out["encoder_sv2_median"] < 1e-6 < out["encoder_sv1_median"]
    # yaw is recovered, pitch (uniform, independent) is not: about half the variance
    assert 0.4 < out["encoder_action_r2"] < 0.6


def test_rollout_stats_of_emfac_report_its_encoder():
    torch.manual_seed(0)
    trainer = Trainer(compose("emfac_2v2", TINY + ["trainer.num_threads=1"]))
    out = rollout_stats(trainer, games=4, head=10)
    assert out["encoder_sv1_median"] >= out["encoder_sv2_median"] >= out["encoder_sv2_p05"] >= 0
    assert "encoder_sv1_median" not in rollout_stats(
        Trainer(compose("itd3_2v2", TINY + ["trainer.num_threads=1"])), games=4, head=10)
