"""The PettingZoo face of the game, and TorchRL's own wrapper around it."""

import numpy as np
import pytest
from perimeter_defense import parallel_env
from pettingzoo.test import parallel_api_test


@pytest.mark.parametrize("n", [1, 3])
def test_parallel_api(n):
    parallel_api_test(parallel_env(n_defenders=n, seed=0), num_cycles=300)


def test_agents_leave_when_done_and_metrics_arrive_at_the_end():
    env = parallel_env(n_defenders=4, seed=2)
    obs, infos = env.reset(seed=5)
    assert sorted(obs) == env.possible_agents
    rng = np.random.default_rng(0)
    seen_fewer = False
    while env.agents:
        n_before = len(env.agents)
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, _, term, trunc, infos = env.step(actions)
        gone = [a for a in obs if term[a] or trunc[a]]
        assert len(env.agents) == n_before - len(gone)
        seen_fewer |= 0 < len(env.agents) < 4
    assert seen_fewer  # agents leave one by one, not only all at once
    last = infos[next(iter(infos))]
    assert {"success_rate", "collision_rate", "breaches", "episode_reward"} <= set(last)


def test_torchrl_pettingzoo_wrapper_rollout():
    from torchrl.envs import PettingZooWrapper

    env = PettingZooWrapper(parallel_env(n_defenders=3, seed=0), use_mask=True)
    td = env.rollout(20)
    group = next(iter(env.group_map))
    assert td["next", group, "reward"].shape[-2] == 3
    assert td[group, "observation"].shape[-1] == 3 * 3 + 9
