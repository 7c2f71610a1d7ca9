"""The one evaluation both sides of a peer benchmark are scored by: a deterministic policy on
gymnasium episodes reset with fixed seeds. It imports nothing of the project, so a peer's own
virtual environment runs it too (``benchmarks/peer_sb3.py``).

>>> import numpy as np
>>> out = evaluate(lambda obs: np.zeros(1, dtype=np.float32), episodes=2, seed=7)
>>> out["episodes"], out["eval_steps"]
(2, 400)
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
