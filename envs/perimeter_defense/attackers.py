"""The attackers' plan: the Hungarian assignment of defenders to attackers on the Nash payoff
at reset, and each attacker's optimal breach point against its defender, replanned as the
game goes (paper Section III; docs/environment.md).
"""
from __future__ import annotations

import torch
from scipy.optimize import linear_sum_assignment

from .nash import optimal_breach_point


class AttackerPlanning:
    """The assignment and the replanning of :class:`PerimeterDefenseEnv` (it reads the
    environment's state tensors)."""

    def _assign(self, payoff: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Hungarian assignment per environment on cost = payoff (k, n, m).

        Returns each defender's attacker (k, n) and each attacker's defender (k, m). With
        unequal numbers, a defender left out takes the attacker of least payoff, and an
        attacker left out plans against the defender of least payoff (the one that threatens
        it most).
        """
        cost = payoff.detach().to("cpu", torch.float64).numpy()
        k = cost.shape[0]
        d_target = cost.argmin(axis=2)
        a_defender = cost.argmin(axis=1)
        for e in range(k):
            rows, cols = linear_sum_assignment(cost[e])
            d_target[e, rows] = cols
            a_defender[e, cols] = rows
        return (
            torch.as_tensor(d_target, device=self.device),
            torch.as_tensor(a_defender, device=self.device),
        )

    def _gather_attackers(self, x: torch.Tensor) -> torch.Tensor:
        """Each defender's assigned attacker's entry of ``x`` (E, m, ...) -> (E, n, ...)."""
        if x.dim() == 2:
            return x.gather(1, self.d_target)
        return x.gather(1, self.d_target.unsqueeze(-1).expand(-1, -1, x.shape[-1]))

    def _replan(self, alive: torch.Tensor) -> None:
        ty = self.a_defender
        d_pos = self.d_pos.gather(1, ty.unsqueeze(-1).expand(-1, -1, 3))
        d_speed = self.params.speed[self.d_type.gather(1, ty)]
        breach, _ = optimal_breach_point(
            d_pos, self.a_pos, self.cfg.radius, self.cfg.attacker_speed, d_speed
        )
        d_live = ~self.d_done.gather(1, ty)
        self.a_breach = torch.where((alive & d_live).unsqueeze(-1), breach, self.a_breach)
