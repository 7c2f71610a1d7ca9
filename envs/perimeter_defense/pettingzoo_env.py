"""The same simulation as a PettingZoo ``ParallelEnv`` (one environment, agent-keyed dicts)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .env import GROUP, PerimeterDefenseEnv


class PerimeterDefenseParallelEnv(ParallelEnv):
    """Agents ``defender_0 .. defender_{n-1}``; an agent leaves ``agents`` once it is done.

    Observations and actions are float32 arrays of the TorchRL environment's per-defender
    shapes; ``infos[agent]`` carries ``dynamics_type``, ``intercepted`` and ``collided``, and,
    at the episode's end, the episode metrics.
    """

    metadata: ClassVar[dict] = {"name": "perimeter_defense_v0", "render_modes": []}

    def __init__(self, n_defenders: int = 5, n_attackers: int | None = None,
                 seed: int | None = None, **config):
        self._env = PerimeterDefenseEnv(n_defenders, n_attackers, batch_size=(), seed=seed,
                                        **config)
        self.possible_agents = [f"defender_{i}" for i in range(n_defenders)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._td = None
        self.render_mode = None
        # one space object per agent, returned every time (the PettingZoo API test checks)
        self._observation_spaces = {
            a: spaces.Box(-np.inf, np.inf, shape=(self._env.obs_dim,), dtype=np.float32)
            for a in self.possible_agents
        }
        self._action_spaces = {
            a: spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32) for a in self.possible_agents
        }

    def observation_space(self, agent):
        return self._observation_spaces[agent]

    def action_space(self, agent):
        return self._action_spaces[agent]

    def state(self) -> np.ndarray:
        return self._td["state"].cpu().numpy()

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._env.set_seed(seed)
        self._td = self._env.reset()
        self.agents = list(self.possible_agents)
        obs = self._td[GROUP, "observation"].cpu().numpy()
        return {a: obs[i] for i, a in enumerate(self.agents)}, {
            a: self._agent_info(self._td, i) for i, a in enumerate(self.agents)
        }

    def step(self, actions):
        n = self._env.n_defenders
        action = torch.zeros(n, 2)
        for agent, act in actions.items():
            action[self._index[agent]] = torch.as_tensor(np.asarray(act, dtype=np.float32))
        td = self._td.clone(False)
        td.set((GROUP, "action"), action.to(self._env.device))
        out = self._env.step(td)["next"]
        self._td = out
        obs = out[GROUP, "observation"].cpu().numpy()
        reward = out[GROUP, "reward"].squeeze(-1).cpu().numpy()
        terminated = out[GROUP, "terminated"].squeeze(-1).cpu().numpy()
        truncated = bool(out["truncated"].item())
        episode_over = bool(out["done"].item())
        observations, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for agent in self.agents:
            i = self._index[agent]
            observations[agent] = obs[i]
            rewards[agent] = float(reward[i])
            terms[agent] = bool(terminated[i]) or (episode_over and not truncated)
            truncs[agent] = truncated and not terms[agent]
            infos[agent] = self._agent_info(out, i)
            if episode_over:
                infos[agent].update(
                    success_rate=float(out["success_rate"].item()),
                    collision_rate=float(out["collision_rate"].item()),
                    breaches=float(out["breaches"].item()),
                    episode_reward=float(out["episode_reward"].item()),
                )
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return observations, rewards, terms, truncs, infos

    @staticmethod
    def _agent_info(td, i):
        return {
            "dynamics_type": int(td[GROUP, "dynamics_type"][i]),
            "intercepted": bool(td[GROUP, "intercepted"][i]),
            "collided": bool(td[GROUP, "collided"][i]),
        }

    def close(self):
        pass


def parallel_env(**config) -> PerimeterDefenseParallelEnv:
    """A PettingZoo ``ParallelEnv`` over the game; ``config`` as for the TorchRL environment."""
    return PerimeterDefenseParallelEnv(**config)
