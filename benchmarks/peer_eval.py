"""The one evaluation both sides of a peer benchmark are scored by: a deterministic policy on
episodes reset with fixed seeds, gymnasium's (:func:`evaluate`) or VMAS's
(:func:`evaluate_vmas`). It imports nothing of the project, so a peer's own virtual
environment runs it too (``benchmarks/peer_sb3.py``, ``benchmarks/peer_benchmarl.py``).

>>> import numpy as np
>>> out = evaluate(lambda obs: np.zeros(1, dtype=np.float32), episodes=2, seed=7)
>>> out["episodes"], out["eval_steps"]
(2, 400)

A VMAS policy maps the agents' observations (a list, one ``(episodes, obs_dim)`` tensor per
agent) to their actions (a list of ``(episodes, 2)`` tensors in the agents' force range):

>>> import torch
>>> out = evaluate_vmas(lambda obs: [torch.zeros(len(o), 2) for o in obs], episodes=2, seed=7)
>>> out["episodes"], out["eval_steps"], out == evaluate_vmas(
...     lambda obs: [torch.zeros(len(o), 2) for o in obs], episodes=2, seed=7)
(2, 200, True)
"""
from __future__ import annotations

import statistics


def evaluate(policy, task: str = "Pendulum-v1", episodes: int = 20, seed: int = 100_000) -> dict:
    """Mean and population std of the episode return of ``policy(obs) -> env action`` over
    ``episodes`` episodes, episode ``i`` reset with seed ``seed + i``."""
    import gymnasium as gym

    env = gym.make(task)
    returns, steps = [], 0
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total += float(reward)
            steps += 1
            done = terminated or truncated
        returns.append(total)
    env.close()
    return {"task": task, "episodes": episodes, "eval_seed": seed, "eval_steps": steps,
            "return_mean": statistics.fmean(returns), "return_std": statistics.pstdev(returns),
            "returns": returns}


def evaluate_vmas(policy, task: str = "navigation", n_agents: int = 3, episodes: int = 100,
                  seed: int = 100_000, max_steps: int = 100) -> dict:
    """Mean and population std of the return of ``policy(obs list) -> action list`` on
    ``episodes`` VMAS games played side by side (``vmas.make_env(task, num_envs=episodes,
    seed=seed, max_steps=max_steps)``, the scenario's own defaults otherwise, continuous
    actions).

    An episode's return is the reward each agent collected until its game was done (all
    agents on their goals, or ``max_steps`` steps), averaged over the agents: the trainer's
    ``episode_reward``. ``obs_checksum`` (the sum of the first observations) tells that two
    sides played the same games.
    """
    import torch
    import vmas

    env = vmas.make_env(task, num_envs=episodes, device="cpu", continuous_actions=True,
                        seed=seed, max_steps=max_steps, n_agents=n_agents)
    obs = env.reset(seed=seed)
    checksum = float(torch.stack(obs).double().sum())
    totals = torch.zeros(episodes, n_agents, dtype=torch.float64)
    alive = torch.ones(episodes, dtype=torch.bool)
    steps = 0
    with torch.no_grad():
        while alive.any():
            actions = [torch.as_tensor(a, dtype=torch.float32) for a in policy(obs)]
            obs, rewards, dones, _ = env.step(actions)
            totals += torch.stack(rewards, -1).double() * alive.unsqueeze(-1)
            steps += int(alive.sum())
            alive &= ~dones
    returns = totals.mean(-1).tolist()
    return {"task": f"vmas/{task}", "episodes": episodes, "eval_seed": seed,
            "eval_steps": steps, "obs_checksum": checksum,
            "return_mean": statistics.fmean(returns), "return_std": statistics.pstdev(returns),
            "returns": returns}
