"""The reference planner: its intercept geometry against brute force, and what it reaches."""
import math

import pytest
import torch
from perimeter_defense import PerimeterDefenseEnv, RuleBasedPolicy
from perimeter_defense.planner import InterceptPlanner, intercept_time


def test_intercept_time_matches_a_brute_force_search():
    g = torch.Generator().manual_seed(0)
    rel = torch.randn(400, 3, generator=g) * 2
    vel = torch.randn(400, 3, generator=g) * 0.4
    speed = 0.1 + 0.5 * torch.rand(400, generator=g)
    t = intercept_time(rel, vel, speed)
    grid = torch.linspace(0, 60, 600_001, dtype=torch.float64)
    for i in range(0, 400, 16):
        gap = (rel[i].double() + vel[i].double() * grid[:, None]).norm(dim=-1) - speed[i] * grid
        reached = (gap <= 0).nonzero()
        if reached.numel() == 0:
            assert t[i] == math.inf or t[i] > 59.9
        else:
            assert t[i].item() == pytest.approx(grid[reached[0, 0]].item(), abs=2e-3)


def play(env, policy, games):
    """Success and collision rates over one batch of games (each game's first end)."""
    td = env.reset()
    success = torch.full((games,), float("nan"))
    collisions = torch.zeros(games)
    for _ in range(500):
        td = policy(td)
        td, nxt = env.step_and_maybe_reset(td)
        done = td["next", "done"].reshape(games) & success.isnan()
        success[done] = td["next", "success_rate"].reshape(games)[done]
        collisions[done] = td["next", "collision_rate"].reshape(games)[done]
        if not success.isnan().any():
            return success.mean().item(), collisions.mean().item()
        td = nxt
    raise AssertionError("games did not end")


@pytest.mark.parametrize("privileged", [True, False])
def test_the_planner_intercepts_nearly_every_attacker(privileged):
    env = PerimeterDefenseEnv(4, batch_size=(24,), seed=3, action_repeat=4)
    ours, ours_coll = play(env, InterceptPlanner(env, privileged=privileged), 24)
    env.set_seed(3)
    rule, rule_coll = play(env, RuleBasedPolicy(env), 24)
    assert ours >= 0.85 and ours > rule + 0.25
    assert ours_coll <= rule_coll


def test_the_observation_only_planner_reads_the_observation_alone():
    env = PerimeterDefenseEnv(3, batch_size=(5,), seed=1, action_repeat=4)
    full, bare = InterceptPlanner(env, privileged=False), InterceptPlanner(env, privileged=False)
    td = env.reset()
    for _ in range(12):
        only_obs = td.select(("defenders", "observation"))
        a = bare(only_obs)["defenders", "action"]
        td = full(td)
        torch.testing.assert_close(a, td["defenders", "action"])
        td = env.step(td)["next"]
    with pytest.raises(KeyError):
        InterceptPlanner(env, privileged=True)(td.select(("defenders", "observation")))


def test_without_the_turn_rate_a_memoryless_law_loses_the_acceleration_types():
    """The acceleration types' heading is a second-order plant: the planner with no memory
    intercepts with them only when the observation carries the own turn rate."""
    def success(turn_rate):
        env = PerimeterDefenseEnv(4, batch_size=(16,), seed=5, action_repeat=4,
                                  dynamics_types=(8, 9, 10, 11), obs_turn_rate=turn_rate)
        return play(env, InterceptPlanner(env, privileged=False, memory=False), 16)[0]

    blind, seeing = success(False), success(True)
    assert seeing >= 0.8 and seeing > blind + 0.4
