"""The 3D heterogeneous perimeter-defense game of the EMFAC paper, as a TorchRL environment.

- :class:`PerimeterDefenseEnv`: the batched TorchRL environment;
- :func:`parallel_env`: the same simulation as a PettingZoo ``ParallelEnv``;
- :mod:`perimeter_defense.nash`: the optimal breach point, the Nash strategies, the winning regions;
- :class:`RuleBasedPolicy`: the paper's scripted baseline.
"""

from .config import GameConfig
from .dynamics import dynamics_table
from .env import GROUP, PerimeterDefenseEnv, observation_layout
from .pettingzoo_env import PerimeterDefenseParallelEnv, parallel_env
from .policies import RuleBasedPolicy

__all__ = [
    "GROUP",
    "GameConfig",
    "PerimeterDefenseEnv",
    "PerimeterDefenseParallelEnv",
    "RuleBasedPolicy",
    "dynamics_table",
    "observation_layout",
    "parallel_env",
]
