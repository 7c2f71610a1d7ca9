"""The scaling block: success against n, and each ablated part's effect against n."""
import itertools

import numpy as np

from emfac.experiments.scaling import effect_rows, effect_trend, scaling_block
from emfac.experiments.stats import Stats


def _rows(algo, scale, successes, collision=0.01):
    return [{"algo": algo, "scale": scale, "seed": i, "success_rate": s,
             "collision_rate": collision, "test_reward": 10 * s, "wall_time_s": 60.0,
             "code": "clean"} for i, s in enumerate(successes)]


ARMS = {  # (scale, algo): successes
    (5, "emfac"): [0.90, 0.91, 0.92], (5, "emfac_wo_emf"): [0.85, 0.86, 0.87],
    (20, "emfac"): [0.90, 0.91, 0.92], (20, "emfac_wo_emf"): [0.89, 0.90, 0.93],
    (50, "emfac"): [0.80, 0.81, 0.82], (50, "emfac_wo_emf"): [0.70, 0.72, 0.74],
    (50, "emfac_wo_att_s"): [0.85, 0.86, 0.88],
}


def _groups():
    return {(s, a, "default"): _rows(a, s, v) for (s, a), v in ARMS.items()}


def _pairs_p(x, y):
    """P(X > Y) over every pair of runs, ties counting half: the point rliable estimates."""
    return np.mean([1.0 if a > b else 0.5 if a == b else 0.0
                    for a, b in itertools.product(x, y)])


def test_each_effect_is_the_difference_of_means_with_the_pairs_probability():
    rows = effect_rows(_groups(), Stats(200), "local", "emfac_wo_emf")
    assert [r[0] for r in rows] == [5, 20, 50]
    for s, _x, _y, d, p, v in rows:
        x, y = ARMS[(s, "emfac")], ARMS[(s, "emfac_wo_emf")]
        assert abs(d - (np.mean(x) - np.mean(y))) < 1e-12
        assert abs(p[0] - _pairs_p(x, y)) < 1e-9
    assert [r[5] for r in rows] == ["ahead", "not separated", "ahead"]
    # w/o Att-S has runs at 50v50 alone, where it is above EMFAC
    (s, *_, d, p, v), = effect_rows(_groups(), Stats(200), "local", "emfac_wo_att_s")
    assert (s, v) == (50, "behind") and d < 0


def test_the_reading_says_what_the_tables_hold():
    block = scaling_block(_groups(), Stats(200), "local")
    assert ("EMFAC − w/o EMF: +0.050 at 5v5, +0.003 at 20v20, +0.090 at 50v50; larger at "
            "50v50 than at 5v5, separated at 5v5, 50v50 only.") in block
    assert "EMFAC − w/o Att-S: -0.053 at 50v50; measured at 50v50 only, behind there." in block
    # the grid of the paper's large scales is incomplete at both, and says how to train it
    assert "not complete at 30v30, 50v50" in block and "'scales=[50]'" in block
    # a not-separated row gives the seeds a separation would take; a separated one does not
    line = next(x for x in block.splitlines() if x.startswith("| 20v20 | 3, 3 |"))
    assert line.split("|")[5].strip() == "not separated" and line.split("|")[6].strip().isdigit()


def test_one_run_a_side_gives_a_difference_and_no_interval():
    groups = {(30, "emfac", "default"): _rows("emfac", 30, [0.9]),
              (30, "emfac_wo_emf", "default"): _rows("emfac_wo_emf", 30, [0.8])}
    (s, _x, _y, d, p, v), = effect_rows(groups, Stats(200), "local", "emfac_wo_emf")
    assert (s, p, v) == (30, None, "-") and abs(d - 0.1) < 1e-12
    block = scaling_block(groups, Stats(200), "local")
    assert "| 30v30 | 1, 1 | +0.100 | - | - | - |" in block


def test_the_trend_names_each_way_an_effect_can_go():
    assert effect_trend([(5, 0.1, "ahead"), (50, 0.0, "behind")]) == \
        "smaller at 50v50 than at 5v5, ahead at 5v5 and behind at 50v50"
    assert effect_trend([(5, 0.0, "not separated"), (50, 0.0, "-")]) == \
        "the same at 50v50 than at 5v5, separated at no scale"
