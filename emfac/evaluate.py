"""Deterministic evaluation on a separately seeded batched environment.

Success rate, collision rate and test reward are read from the environment's own episode
outcome fields (``success_rate``, ``collision_rate``, ``episode_reward``, ``breaches`` at
the root of ``td["next"]``) at each game's first ``done``, never recomputed here, and
averaged over ``eval.episodes`` episodes. The rule-based recipe goes through this same code.
"""
from __future__ import annotations

import math

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from emfac.envs import make_env

METRICS = ("success_rate", "collision_rate", "episode_reward", "breaches")


@torch.no_grad()
def evaluate(policy, cfg, episodes: int | None = None, env=None) -> dict:
    episodes = int(episodes or cfg.eval.episodes)
    num_envs = min(episodes, int(cfg.eval.num_envs))
    rounds = math.ceil(episodes / num_envs)
    if env is None:
        env = make_env(cfg, num_envs, seed=int(cfg.eval.seed))
    else:
        env.set_seed(int(cfg.eval.seed))  # the same games at every evaluation
    values = {k: [] for k in METRICS}
    lengths = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(rounds):
            td = env.reset()
            finished = torch.zeros(num_envs, dtype=torch.bool)
            steps = torch.zeros(num_envs, dtype=torch.long)
            for _t in range(int(cfg.eval.max_steps)):
                td = policy(td)
                td, td_next_root = env.step_and_maybe_reset(td)
                nxt = td["next"]
                done = nxt["done"].reshape(num_envs)
                steps += (~finished).long()
                new = done & ~finished
                if new.any():
                    for k in METRICS:
                        values[k].append(nxt[k].reshape(num_envs)[new])
                    lengths.append(steps[new].clone())
                    finished |= new
                if finished.all():
                    break
                td = td_next_root
            if not finished.all():
                raise RuntimeError(
                    f"evaluation: {int((~finished).sum())} games did not end within "
                    f"eval.max_steps={cfg.eval.max_steps} steps"
                )
    cat = {k: torch.cat(v)[:episodes].double() for k, v in values.items()}
    out = {
        "success_rate": cat["success_rate"].mean().item(),
        "collision_rate": cat["collision_rate"].mean().item(),
        "test_reward": cat["episode_reward"].mean().item(),
        "breaches": cat["breaches"].mean().item(),
        "success_rate_std": cat["success_rate"].std(unbiased=False).item(),
        "collision_rate_std": cat["collision_rate"].std(unbiased=False).item(),
        "test_reward_std": cat["episode_reward"].std(unbiased=False).item(),
        "episode_length": torch.cat(lengths)[:episodes].double().mean().item(),
        "episodes": episodes,
    }
    return out
