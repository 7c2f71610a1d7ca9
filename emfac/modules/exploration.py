"""Exploration noise whose scale depends on each agent's dynamics type.

One noise scale does not suit every control law of the perimeter game: a velocity-controlled
rotorcraft turns the noise straight into heading error (0.1 is 18 degrees), while a missile
integrates its turn command and smooths it out. :class:`PerTypeGaussianNoise` is TorchRL's
``AdditiveGaussianModule`` (same spec projection, off under ``ExplorationType.DETERMINISTIC``)
with a standard deviation per agent, looked up from the agent's ``dynamics_type`` each step.

:func:`sigma_by_control` builds the perimeter game's table from one scale per control variant
(``algo.exploration_noise_by_control``).

>>> import torch
>>> from tensordict import TensorDict
>>> from torchrl.data import Bounded, Composite
>>> spec = Composite({("defenders", "action"): Bounded(-1, 1, (3, 2))})
>>> noise = PerTypeGaussianNoise(spec, torch.tensor([0.0, 0.5]), ("defenders", "action"),
...                              ("defenders", "dynamics_type"))
>>> td = TensorDict({("defenders", "action"): torch.zeros(4, 3, 2),
...                  ("defenders", "dynamics_type"): torch.tensor([[0, 1, 0]] * 4)}, [4])
>>> a = noise(td)["defenders", "action"]
>>> bool((a[:, [0, 2]] == 0).all()), bool((a[:, 1] != 0).all())  # type 0 has sigma 0
(True, True)
>>> sigma_by_control({"missile_agile": 0.1, "missile_sluggish": 0.1}, 0.05)[[0, 7, 8, 15]]
tensor([0.1000, 0.1000, 0.0500, 0.0500])
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import AdditiveGaussianModule


class PerTypeGaussianNoise(AdditiveGaussianModule):
    """``action + sigma_by_type[type] * N(0, 1)``, projected on the action spec.

    Args:
        spec: the action spec (a ``Composite`` holding ``action_key``, as TorchRL's module).
        sigma_by_type: ``(n_types,)`` standard deviations, one per dynamics type.
        action_key: the action entry, ``(*B, n_agents, action_dim)``.
        type_key: the agents' types, ``(*B, n_agents)`` int64.
    """

    def __init__(self, spec, sigma_by_type: torch.Tensor, action_key: NestedKey,
                 type_key: NestedKey):
        sigma_by_type = torch.as_tensor(sigma_by_type, dtype=torch.float32)
        if sigma_by_type.ndim != 1 or bool((sigma_by_type < 0).any()):
            raise ValueError(f"sigma_by_type must be a 1-d tensor of scales >= 0, got "
                             f"{sigma_by_type.tolist()}")
        top = float(sigma_by_type.max())
        super().__init__(spec=spec, sigma_init=top, sigma_end=top, annealing_num_steps=1,
                         action_key=action_key)
        self.type_key = type_key
        self.in_keys = [*self.in_keys, type_key]
        self.register_buffer("sigma_by_type", sigma_by_type)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if exploration_type() in (ExplorationType.RANDOM, None):
            action = tensordict.get(self.action_key)
            types = tensordict.get(self.type_key)
            sigma = self.sigma_by_type.to(action.device)[types].unsqueeze(-1)
            noisy = action + torch.randn_like(action) * sigma
            tensordict.set(self.action_key, self.spec[self.action_key].project(noisy))
        return tensordict


def sigma_by_control(by_control: dict, default: float) -> torch.Tensor:
    """``(16,)`` scales of the perimeter game's dynamics types: ``by_control[name]`` for the
    types of the control variant ``name`` (``perimeter_defense.dynamics.CONTROL_NAMES``, the
    variant of type ``t`` is ``t // 4``), ``default`` for the variants it does not name."""
    from perimeter_defense.dynamics import CONTROL_NAMES, N_TYPES

    unknown = sorted(set(by_control) - set(CONTROL_NAMES))
    if unknown:
        raise ValueError(f"unknown control variant(s) {', '.join(unknown)}; the game's are "
                         f"{', '.join(CONTROL_NAMES)}")
    per_variant = [float(by_control.get(name, default)) for name in CONTROL_NAMES]
    return torch.tensor([per_variant[t // 4] for t in range(N_TYPES)])


__all__ = ["PerTypeGaussianNoise", "sigma_by_control"]
