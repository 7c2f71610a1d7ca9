"""The claims page: the verdict rule and the seeds a separation would need."""
import numpy as np
import pytest

from emfac.experiments.claims import _one_way, claims_block, seeds_to_separate
from emfac.experiments.stats import Stats


def _arm(mean, std, n=3):
    """``n`` runs with exactly this mean and population std."""
    z = np.linspace(-1, 1, n)
    return list(mean + std * z / z.std())


def _auc_sd(a_mean, b_mean, std, n, sims, rng):
    """The Monte Carlo spread of the empirical P(X > Y) over pairs, n runs per arm."""
    x = rng.normal(a_mean, std, (sims, n, 1))
    y = rng.normal(b_mean, std, (sims, 1, n))
    return float(((x > y).mean((1, 2))).std())


@pytest.mark.parametrize("diff", [0.02, 0.01])
def test_the_seeds_to_separate_match_a_monte_carlo_of_the_pairs_statistic(diff):
    std, rng = 0.015, np.random.default_rng(0)
    n = seeds_to_separate(_arm(0.9 + diff, std), _arm(0.9, std))
    a = 0.5 * (1 + __import__("math").erf(diff / std / 2))  # Phi(d / sqrt 2)
    # at n the 95 % half-width lies inside the gap to 0.5, and one seed fewer it does not
    assert a - 0.5 > 1.96 * _auc_sd(0.9 + diff, 0.9, std, n, 20_000, rng) * 0.9
    if n > 4:
        assert a - 0.5 < 1.96 * _auc_sd(0.9 + diff, 0.9, std, n - 1, 20_000, rng) * 1.1


def test_a_smaller_difference_or_a_wider_spread_needs_more_seeds():
    counts = [seeds_to_separate(_arm(0.9 + d, 0.02), _arm(0.9, 0.02))
              for d in (0.03, 0.01, 0.003)]
    assert counts[0] < counts[1] < counts[2]
    assert seeds_to_separate(_arm(0.91, 0.01), _arm(0.9, 0.01)) < \
        seeds_to_separate(_arm(0.91, 0.03), _arm(0.9, 0.03))
    # the sign of the difference does not matter; equal means never separate
    assert seeds_to_separate(_arm(0.9, 0.02), _arm(0.91, 0.02)) == \
        seeds_to_separate(_arm(0.91, 0.02), _arm(0.9, 0.02))
    assert seeds_to_separate(_arm(0.9, 0.02), _arm(0.9, 0.03)) is None
    # asked of arms that did not separate: never fewer runs than they hold
    assert seeds_to_separate(_arm(0.95, 0.001, 5), _arm(0.9, 0.001, 5)) == 6


def test_a_claim_holds_fails_or_is_not_separated_by_the_interval():
    assert _one_way((0.9, (0.6, 1.0))) == "holds"
    assert _one_way((0.1, (0.0, 0.4))) == "fails"
    assert _one_way((0.1, (0.0, 0.4)), want="behind") == "holds"
    assert _one_way((0.6, (0.3, 0.9))) == "not separated"
    assert _one_way(None) == "too few runs"


def _rows(algo, scale, successes, collision=0.01):
    return [{"algo": algo, "scale": scale, "seed": i, "success_rate": s,
             "collision_rate": collision, "test_reward": 10 * s, "wall_time_s": 60.0,
             "code": "clean"} for i, s in enumerate(successes)]


def test_the_claims_table_reads_the_groups_it_is_given():
    groups = {(5, "emfac", "default"): _rows("emfac", 5, [0.90, 0.91, 0.92], 0.002),
              (5, "itd3", "default"): _rows("itd3", 5, [0.80, 0.81, 0.82], 0.001),
              (5, "mtmfac", "default"): _rows("mtmfac", 5, [0.905, 0.91, 0.915], 0.003)}
    table = claims_block(groups, Stats(200), "local")
    best = next(line for line in table.splitlines() if "EMFAC best at 5v5 on success" in line)
    assert "not separated (mtmfac not separated)" in best and "itd3" not in best.split("|")[5]
    least = next(line for line in table.splitlines() if "EMFAC collides least at 5v5" in line)
    assert "fails (itd3 collide less)" in least
    assert "not trained" in table  # the ablation's variants have no runs here
    assert "not run" in table and "'scales=[50]'" in table
