"""Stable-Baselines3's TD3 on Pendulum-v1 with ``itd3_pendulum``'s settings, run inside the
peer's own virtual environment by ``benchmarks/peers.py``; prints one JSON line.

    .peers/sb3/bin/python benchmarks/peer_sb3.py --seed 0 --steps 20000

The settings, key by key against ``recipes/envs/pendulum.yaml``: net [400, 300] for actor
and critics, Adam 1e-3 for both, buffer 200 000, batch 256, gamma 0.98, tau 0.005, one
gradient step per environment step from step 1 000 (uniform random actions before), Gaussian
exploration noise 0.1 of the action range's half width, target noise 0.2 clipped at 0.5,
policy delay 2, one torch thread.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--eval-seed", type=int, default=100_000)
    a = p.parse_args()
    import numpy as np
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    high = float(env.action_space.high[0])
    model = TD3("MlpPolicy", env, learning_rate=1e-3, buffer_size=200_000, learning_starts=1000,
                batch_size=256, tau=0.005, gamma=0.98, train_freq=1, gradient_steps=1,
                action_noise=NormalActionNoise(np.zeros(1), 0.1 * high * np.ones(1)),
                policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5,
                policy_kwargs={"net_arch": [400, 300]}, seed=a.seed, device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=a.steps)
    wall = time.perf_counter() - start
    sys.path.insert(0, str(Path(__file__).parent))
    from peer_eval import evaluate

    ev = evaluate(lambda obs: model.predict(obs, deterministic=True)[0],
                  episodes=a.eval_episodes, seed=a.eval_seed)
    import stable_baselines3

    print(json.dumps({"side": f"Stable-Baselines3 {stable_baselines3.__version__}",
                      "seed": a.seed, "steps": a.steps, "wall_s": wall,
                      "updates": max(a.steps - 1000, 0), **ev}))


if __name__ == "__main__":
    main()
