"""The deployment faults of :class:`PerimeterDefenseEnv`: sensor noise and latency, wind gusts,
a lost defender (docs/deployment.md). Each is off by default (``GameConfig``) and then costs
nothing in the step; each draws from the environment's own fault generator, so switching one
on leaves the game's other random draws as they were.
"""
from __future__ import annotations

import math

import torch

from .dynamics import wrap_angle
from .observation import OTHER_DIM


class DeploymentFaults:
    """The faults' part of :class:`PerimeterDefenseEnv` (it reads the environment's state)."""

    def _noise_columns(self) -> None:
        """The observation's position, angle and yaw columns (the noise's targets)."""
        n, L = self.n_defenders, self.obs_layout
        o, t = L["others"].start, L["target"].start
        others = [o + OTHER_DIM * k for k in range(n - 1)]
        pos = [0, 1, 2, *others, t]
        ang = [3, 4, *(c + 1 for c in others), *(c + 2 for c in others), t + 1, t + 2]
        yaw = [3, *(c + 2 for c in others), t + 2]
        dev = self.device
        self._pos_cols = torch.tensor(pos, device=dev)
        self._ang_cols = torch.tensor(sorted(ang), device=dev)
        self._yaw_cols = torch.tensor(yaw, device=dev)

    def _lose_defender(self) -> None:
        """The configured defender of every game at ``defender_loss_step`` drops out."""
        now = (self.steps == self.cfg.defender_loss_step) & ~self.terminated
        if now.any():
            lost = torch.zeros_like(self.d_lost)
            lost[now, self.loss_index[now]] = True
            lost &= ~self.d_done
            self.d_lost |= lost
            self.d_done |= lost

    def _gust(self) -> torch.Tensor:
        """The gusts' air velocity (E, 3) this step: a 1 - cos pulse of peak
        ``wind_gust_speed`` and length ``wind_gust_duration``, started at ``wind_gust_rate``."""
        cfg, E = self.cfg, self.n_envs
        active = self.gust_time < cfg.wind_gust_duration
        start = ~active & (
            torch.rand(E, generator=self._fault_rng, device=self.device)
            < cfg.wind_gust_rate * cfg.dt
        )
        angle = 2 * math.pi * torch.rand(E, generator=self._fault_rng, device=self.device)
        direction = torch.stack((angle.cos(), angle.sin()), -1)
        self.gust_dir = torch.where(start.unsqueeze(-1), direction, self.gust_dir)
        self.gust_time = torch.where(start, torch.zeros_like(self.gust_time),
                                     self.gust_time) + cfg.dt
        s = self.gust_time
        on = s < cfg.wind_gust_duration
        speed = torch.where(
            on, 0.5 * cfg.wind_gust_speed * (1 - torch.cos(2 * math.pi * s / cfg.wind_gust_duration)),
            torch.zeros_like(s))
        return torch.cat((speed.unsqueeze(-1) * self.gust_dir, torch.zeros_like(s).unsqueeze(-1)), -1)

    def _sense(self, obs: torch.Tensor, reset_idx: torch.Tensor | None) -> torch.Tensor:
        """The observation as the defenders' sensors deliver it: noisy, then ``obs_latency``
        steps late. A reset restarts the delay line of the games being reset."""
        cfg = self.cfg
        measured = obs
        if cfg.obs_noise_position or cfg.obs_noise_angle_deg:
            measured = obs.clone()
            shape = (*obs.shape[:-1],)
            keep = torch.ones(*shape, self.obs_dim, device=self.device)
            if self.n_defenders > 1 and self.d_done.any():
                # the block of a defender that is gone is a convention, not a measurement
                gone = self._others_of(self.d_done).repeat_interleave(OTHER_DIM, -1)
                keep[..., self.obs_layout["others"]] = (~gone).float()
            for cols, sigma in ((self._pos_cols, cfg.obs_noise_position),
                                (self._ang_cols, math.radians(cfg.obs_noise_angle_deg))):
                noise = torch.randn(*shape, len(cols), generator=self._fault_rng,
                                    device=self.device)
                measured[..., cols] += sigma * noise * keep[..., cols]
            measured[..., self._yaw_cols] = wrap_angle(measured[..., self._yaw_cols])
        k = cfg.obs_latency
        if self._obs_hist is None:
            self._obs_hist = measured.unsqueeze(0).repeat(k + 1, 1, 1, 1)
        elif reset_idx is None:
            self._obs_hist = torch.cat((self._obs_hist[1:], measured.unsqueeze(0)))
        else:
            self._obs_hist[:, reset_idx] = measured[reset_idx].unsqueeze(0)
        return self._obs_hist[0]
