"""Scripted defenders: the paper's rule-based baseline and the pure Nash defender."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .env import GROUP, PerimeterDefenseEnv


class RuleBasedPolicy(TensorDictModuleBase):
    """Fly at full speed towards the assigned attacker's optimal breach point, ignoring the wind.

    With ``dodge=True`` (the paper's baseline), a defender closer than ``dodge_distance``
    (default: the safety distance) to another live defender flies a uniformly random direction
    for that step instead. With ``dodge=False`` it is the defender's Nash strategy.

    Reads ``("defenders", "observation" | "breach_point" | "turn_rate" | "dynamics_type")`` and
    writes ``("defenders", "action")`` of shape (*B, n, 2).
    """

    def __init__(self, env: PerimeterDefenseEnv, dodge: bool = True, dodge_distance=None,
                 seed: int = 0):
        super().__init__()
        self.env = env
        self.dodge = dodge
        self.dodge_distance = env.cfg.safety_distance if dodge_distance is None else dodge_distance
        self.in_keys = [(GROUP, k) for k in ("observation", "breach_point", "turn_rate",
                                             "dynamics_type")]
        self.out_keys = [(GROUP, "action")]
        self._rng = torch.Generator(device=env.device)
        self._rng.manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get((GROUP, "observation"))
        own_pos = obs[..., 0:3]
        desired = tensordict.get((GROUP, "breach_point")) - own_pos
        if self.dodge and self.env.n_defenders > 1:
            dist = obs[..., self.env.obs_layout["others"]][..., 0::3]
            too_close = (dist < self.dodge_distance).any(-1, keepdim=True)
            random_dir = torch.randn(desired.shape, generator=self._rng, device=desired.device)
            desired = torch.where(too_close, random_dir, desired)
        tensordict.set((GROUP, "action"), self.env.steer(tensordict, desired))
        return tensordict
