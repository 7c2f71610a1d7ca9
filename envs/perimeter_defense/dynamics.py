"""The 16 defender dynamics types and their batched update.

Three control paradigms (Section III-B of the paper), every one driven by 2 floats in [-1, 1]:

- missile: the action commands the yaw and pitch *rates*, ``rate = a * omega_max``;
- acceleration: the action commands *increments* of the yaw and pitch rates,
  ``rate += a * alpha_max * dt`` (clipped to ``omega_max``), so heading is a double integrator;
- velocity: the action sets the yaw and pitch *directly*, relative to the line of sight to the
  assigned attacker: ``yaw = los_yaw + a_0 * pi``, ``pitch = los_pitch + a_1 * pi / 2``.
  The zero action is pure pursuit and the angular cut (a = +-1) points away from the target,
  where a good policy never goes; an absolute mapping to [-pi, pi] would put a tanh actor at
  a discontinuity whenever the target lies towards -x.

Crossed with two speeds and two wind sensitivities and split the missile paradigm into an
agile and a sluggish airframe: 4 x 2 x 2 = 16 types, ``type = 4 * control + 2 * speed + wind``.
The full table is in docs/environment.md and is printed by ``python -m perimeter_defense.dynamics``.

Every type tracks its commanded velocity ``speed * heading`` through a first-order autopilot
``a = (v_cmd - v) / tau``, and the velocity update is the paper's
``v(t+1) = v(t) + w + a dt`` with the wind increment ``w`` of :mod:`perimeter_defense.wind`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch

# ``python -m perimeter_defense.dynamics`` runs this file again as __main__ after the package
# imported it, and runpy warns about the second copy; the table printer keeps no state that
# the two copies could disagree on.
warnings.filterwarnings("ignore", message="'perimeter_defense.dynamics' found in sys.modules",
                        category=RuntimeWarning)

MISSILE, ACCELERATION, VELOCITY = 0, 1, 2
PARADIGM_NAMES = ("missile", "acceleration", "velocity")
N_TYPES = 16
MAX_PITCH = math.pi / 2 - 0.05
"""Pitch is kept off the poles so that yaw stays defined."""

# (paradigm, omega_max rad/s, alpha_max rad/s^2) for the four control variants.
_CONTROLS = (
    ("missile (agile)", MISSILE, 2.5, 0.0),
    ("missile (sluggish)", MISSILE, 1.2, 0.0),
    ("acceleration", ACCELERATION, 2.5, 6.0),
    ("velocity", VELOCITY, 0.0, 0.0),
)
CONTROL_NAMES = ("missile_agile", "missile_sluggish", "acceleration", "velocity")
"""The four control variants, ``type // 4`` (the summaries' ``success_<name>`` keys)."""
_SPEEDS = (0.3, 0.4)  # R/s, before GameConfig.speed_scale
_WIND_GAINS = (0.5, 1.5)
_TAU = 0.2  # s, autopilot time constant


@dataclass(frozen=True)
class DynamicsType:
    index: int
    name: str
    paradigm: int
    speed: float
    wind_gain: float
    omega_max: float
    alpha_max: float
    tau: float


def dynamics_table() -> list[DynamicsType]:
    """The 16 types, in index order."""
    table = []
    for c, (name, paradigm, omega, alpha) in enumerate(_CONTROLS):
        for s, speed in enumerate(_SPEEDS):
            for w, gain in enumerate(_WIND_GAINS):
                table.append(
                    DynamicsType(4 * c + 2 * s + w, name, paradigm, speed, gain, omega, alpha, _TAU)
                )
    return table


class DynamicsParams:
    """The table as tensors, indexed by type: each attribute has shape (16,)."""

    def __init__(self, speed_scale: float = 1.0, device="cpu", dtype=torch.float32):
        table = dynamics_table()

        def col(name):
            return torch.tensor([getattr(t, name) for t in table], device=device, dtype=dtype)

        self.paradigm = torch.tensor([t.paradigm for t in table], device=device)
        self.speed = col("speed") * speed_scale
        self.wind_gain = col("wind_gain")
        self.omega_max = col("omega_max")
        self.alpha_max = col("alpha_max")
        self.tau = col("tau")


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Map to [-pi, pi)."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def heading_vector(yaw: torch.Tensor, pitch: torch.Tensor) -> torch.Tensor:
    """Unit vector (..., 3) of a heading given by yaw (from +x towards +y) and pitch (up)."""
    cp = torch.cos(pitch)
    return torch.stack((cp * torch.cos(yaw), cp * torch.sin(yaw), torch.sin(pitch)), dim=-1)


def direction_angles(vec: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Yaw and pitch (...,) of vectors (..., 3)."""
    x, y, z = vec.unbind(-1)
    return torch.atan2(y, x), torch.atan2(z, torch.hypot(x, y))


def update_heading(
    paradigm: torch.Tensor,
    omega_max: torch.Tensor,
    alpha_max: torch.Tensor,
    yaw: torch.Tensor,
    pitch: torch.Tensor,
    rate: torch.Tensor,
    action: torch.Tensor,
    los_yaw: torch.Tensor,
    los_pitch: torch.Tensor,
    dt: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One heading step for every defender.

    Shapes: per-defender tensors (...,), ``rate`` and ``action`` (..., 2) (yaw, pitch).
    Returns the new yaw, pitch (rad) and rate (rad/s, (..., 2)).
    """
    om = omega_max.unsqueeze(-1)
    missile_rate = action * om
    accel_rate = torch.clamp(rate + action * (alpha_max * dt).unsqueeze(-1), -om, om)
    is_missile = (paradigm == MISSILE).unsqueeze(-1)
    new_rate = torch.where(is_missile, missile_rate, accel_rate)
    integrated_yaw = yaw + new_rate[..., 0] * dt
    integrated_pitch = pitch + new_rate[..., 1] * dt
    is_velocity = paradigm == VELOCITY
    set_yaw = los_yaw + action[..., 0] * math.pi
    set_pitch = los_pitch + action[..., 1] * (math.pi / 2)
    new_yaw = wrap_angle(torch.where(is_velocity, set_yaw, integrated_yaw))
    new_pitch = torch.clamp(torch.where(is_velocity, set_pitch, integrated_pitch), -MAX_PITCH, MAX_PITCH)
    velocity_rate = torch.stack((wrap_angle(new_yaw - yaw), new_pitch - pitch), -1) / dt
    new_rate = torch.where(is_velocity.unsqueeze(-1), velocity_rate, new_rate)
    return new_yaw, new_pitch, new_rate


def update_velocity(
    velocity: torch.Tensor,
    yaw: torch.Tensor,
    pitch: torch.Tensor,
    speed: torch.Tensor,
    tau: torch.Tensor,
    wind_increment: torch.Tensor,
    dt: float,
) -> torch.Tensor:
    """The paper's ``v(t+1) = v(t) + w + a dt`` with the autopilot ``a = (v_cmd - v) / tau``.

    Shapes: ``velocity``, ``wind_increment`` (..., 3); the rest (...,).
    """
    v_cmd = speed.unsqueeze(-1) * heading_vector(yaw, pitch)
    accel = (v_cmd - velocity) / tau.unsqueeze(-1)
    return velocity + wind_increment + accel * dt


def steer_towards(
    paradigm: torch.Tensor,
    omega_max: torch.Tensor,
    alpha_max: torch.Tensor,
    yaw: torch.Tensor,
    pitch: torch.Tensor,
    rate: torch.Tensor,
    los_yaw: torch.Tensor,
    los_pitch: torch.Tensor,
    desired: torch.Tensor,
    dt: float,
    gain: float = 4.0,
) -> torch.Tensor:
    """The action (..., 2) in [-1, 1] that turns each defender towards ``desired`` (..., 3).

    A proportional controller on the heading error for the missile types, a rate-tracking
    (proportional-derivative) one for the acceleration types, and the exact angles for the
    velocity types. Used by the scripted defenders and by the controllability tests.
    """
    d_yaw, d_pitch = direction_angles(desired)
    err = torch.stack((wrap_angle(d_yaw - yaw), d_pitch - pitch), -1)
    om = omega_max.clamp_min(1e-6).unsqueeze(-1)
    wanted_rate = torch.clamp(err * gain, -om, om)
    # a missile reaches the wanted rate at once; limit it so that it does not overshoot in a step
    wanted_rate = torch.where(wanted_rate.abs() * dt > err.abs(), err / dt, wanted_rate)
    missile = wanted_rate / om
    accel = (wanted_rate - rate) / (alpha_max.clamp_min(1e-6) * dt).unsqueeze(-1)
    velocity = torch.stack(
        (wrap_angle(d_yaw - los_yaw) / math.pi, (d_pitch - los_pitch) / (math.pi / 2)), -1
    )
    p = paradigm.unsqueeze(-1)
    action = torch.where(p == MISSILE, missile, torch.where(p == ACCELERATION, accel, velocity))
    return action.clamp(-1.0, 1.0)


def _print_table() -> None:
    print("| type | control | speed (R/s) | wind gain | omega_max (rad/s) | alpha_max (rad/s^2) | tau (s) |")
    print("|---|---|---|---|---|---|---|")
    for t in dynamics_table():
        print(
            f"| {t.index} | {t.name} | {t.speed:g} | {t.wind_gain:g} | "
            f"{t.omega_max if t.paradigm != VELOCITY else '-'} | "
            f"{t.alpha_max if t.paradigm == ACCELERATION else '-'} | {t.tau:g} |"
        )


if __name__ == "__main__":
    _print_table()
