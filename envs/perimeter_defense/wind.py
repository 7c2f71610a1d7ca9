"""The seeded wind model ``w = f(height, p, v) + N(0, sigma^2)`` of Section III-B.

The air moves horizontally with a log profile in height and a direction that swirls over
position; the body is pushed towards the air's velocity through its autopilot's time constant
and slowed by quadratic drag:

    U(h)     = U_ref * ln(1 + h / z0) / ln(1 + h_ref / z0),          h = max(z, 0)
    chi(p)   = chi_0 + kappa * sin(x / L) * cos(y / L)
    W(p)     = U(h) * (cos chi, sin chi, 0)
    f(h,p,v) = (dt / tau) * W(p) - c_d * dt * |v| v
    w        = g_k * (f + N(0, sigma^2 I))

``chi_0`` is drawn per episode and per environment (from the environment's generator), so the
wind differs between episodes and is the same for the same seed. ``g_k`` is the dynamics type's
wind sensitivity. With the autopilot of :mod:`perimeter_defense.dynamics` the steady velocity
is about ``v_cmd + g_k W``: a defender that ignores the wind drifts by ``g_k W``.
Attackers are not affected (the paper's attackers "navigate wind perturbations with robustness").
"""

from __future__ import annotations

import math

import torch


def air_velocity(pos: torch.Tensor, chi0: torch.Tensor, cfg) -> torch.Tensor:
    """W(p) (..., 3) for positions (..., 3) and per-position base directions chi0 (...,)."""
    x, y, z = pos.unbind(-1)
    h = z.clamp_min(0.0)
    profile = torch.log1p(h / cfg.wind_roughness) / math.log1p(
        cfg.wind_reference_height / cfg.wind_roughness
    )
    speed = cfg.wind_reference_speed * profile
    L = cfg.wind_length_scale
    chi = chi0 + cfg.wind_swirl * torch.sin(x / L) * torch.cos(y / L)
    return torch.stack((speed * torch.cos(chi), speed * torch.sin(chi), torch.zeros_like(speed)), -1)


def wind_increment(
    pos: torch.Tensor,
    vel: torch.Tensor,
    chi0: torch.Tensor,
    gain: torch.Tensor,
    tau: torch.Tensor,
    noise: torch.Tensor,
    cfg,
) -> torch.Tensor:
    """w (..., 3): the velocity increment of one step. ``noise`` is standard normal (..., 3)."""
    f = (cfg.dt / tau).unsqueeze(-1) * air_velocity(pos, chi0, cfg)
    f = f - cfg.wind_drag * cfg.dt * vel.norm(dim=-1, keepdim=True) * vel
    return gain.unsqueeze(-1) * (f + cfg.wind_noise * noise)
