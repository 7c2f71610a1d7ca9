"""The game's configuration: every geometric, kinematic and reward constant, validated.

Units: lengths in perimeter radii (R = 1 by default), time in seconds, speeds in R/s.
The defaults make a default episode last about 100-200 steps and let a scripted Nash
defender win most engagements but not all (see docs/environment.md for the measurement).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .dynamics import N_TYPES


@dataclass
class GameConfig:
    """All fields of the game. Pass any of them as keyword arguments to the environment."""

    # Geometry
    radius: float = 1.0
    """R, the hemisphere's radius."""
    defender_spawn: tuple[float, float] = (0.2, 0.8)
    """Defenders start at a distance from the origin in [lo, hi] * R, z >= 0 (inside)."""
    attacker_spawn: tuple[float, float] = (2.0, 3.0)
    """Attackers start at a distance from the origin in [lo, hi] * R (outside)."""
    attacker_min_elevation: float = 0.0
    """Attackers start with elevation angle in [this, attacker_max_elevation] (radians)."""
    attacker_max_elevation: float = math.pi / 3
    # Speeds and time
    attacker_speed: float = 0.3
    """Scripted attackers' constant speed (R/s)."""
    speed_scale: float = 1.0
    """Multiplies the defender speeds of the dynamics table (docs/environment.md)."""
    dt: float = 0.05
    """Simulation step (s)."""
    max_steps: int = 250
    """Episode cap: the episode is truncated after this many steps."""
    # Outcomes
    capture_radius: float = 0.1
    """epsilon: a live defender this close to a live attacker intercepts it (R)."""
    perimeter_tolerance: float = 0.02
    """delta: an attacker within this distance of the hemisphere has breached it (R)."""
    safety_distance: float = 0.1
    """d_safe: two live defenders closer than this collide (R)."""
    # Attackers
    replan_breach_point: bool = False
    """Re-plan the attackers' breach point against their defender every step."""
    # Defenders
    dynamics_types: tuple[int, ...] | None = None
    """Fix the defenders' dynamics types (one per defender, or one for all); None draws
    them uniformly from the 16 types at every reset."""
    # Wind (docs/environment.md, "Wind")
    wind: bool = True
    wind_reference_speed: float = 0.08
    """U_ref: horizontal wind speed at the reference height (R/s)."""
    wind_reference_height: float = 1.0
    wind_roughness: float = 0.05
    """z0 of the log profile (R)."""
    wind_swirl: float = 0.6
    """kappa: amplitude (rad) of the direction field's variation over position."""
    wind_length_scale: float = 1.0
    """L: length scale of the direction field (R)."""
    wind_drag: float = 0.5
    """c_d: quadratic drag coefficient, the term of f in the agent's velocity (1/R)."""
    wind_noise: float = 0.01
    """sigma: standard deviation of the per-step velocity gust (R/s)."""
    # Observation
    obs_extra_target_features: bool = False
    """Append the breach point relative to self (3) and the attacker's velocity (3)."""
    obs_turn_rate: bool = False
    """Append the own turn rate (yaw, pitch) as a share of the type's maximum rate, in
    [-1, 1]: the state of the acceleration types' second-order heading, which the paper's
    observation leaves out (0 for the velocity types, whose heading has no rate state)."""
    obs_far_distance: float = 5.0
    """Distance written in the block of a defender that is gone (spent)."""
    # Faults of a real deployment (docs/environment.md, "Faults"); all off by default. Their
    # random draws come from a generator of their own, so switching one on leaves the wind and
    # the spawns of the same seed unchanged.
    obs_noise_position: float = 0.0
    """Standard deviation (R) of Gaussian noise on every position and distance the defender
    observes (own x, y, z; the distances to the others and to the target)."""
    obs_noise_angle_deg: float = 0.0
    """Standard deviation (degrees) of Gaussian noise on every observed angle (own yaw and
    pitch; the relative pitch and yaw of the others and of the target)."""
    obs_latency: int = 0
    """k: the observation handed out at step t is the (noisy) observation of step t - k (the
    first one of the episode until k steps have passed)."""
    actuator_tau_scale: float = 1.0
    """Multiplies the autopilot time constant tau of every type (2.0: twice the lag)."""
    wind_gust_speed: float = 0.0
    """Peak horizontal speed (R/s) of a discrete 1 - cos gust added to the air velocity."""
    wind_gust_rate: float = 0.0
    """Gusts start at this rate (1/s, a Bernoulli draw per step and environment)."""
    wind_gust_duration: float = 1.0
    """Length (s) of one gust; its direction is uniform in the horizontal plane."""
    action_repeat: int = 1
    """Simulation steps (of ``dt``) per environment step: the defenders' action is held for
    this many steps and their rewards summed (``max_steps`` still counts simulation steps).
    1 is the paper's game; more widens the action's effect on the return (docs/learning.md).
    The recipes set 4 (``env.kwargs.action_repeat`` in recipes/base.yaml, the learners'
    measured setting); the game's own default stays the paper's 1."""
    action_drop_rate: float = 0.0
    """Probability, per defender and environment step (one decision, action_repeat simulation
    steps), that the control step is dropped: the previous applied action (zero at the start
    of an episode) is held instead."""
    defender_loss_step: int | None = None
    """After this many steps one defender is lost: it stops flying, is done and can no longer
    intercept (None: never)."""
    defender_loss_index: int | None = None
    """Which defender is lost (None: one drawn uniformly per episode)."""
    # Reward (Section III-D)
    reward_step: float = -0.01
    """alpha_1, every step."""
    reward_capture: float = 10.0
    """alpha_2, when the defender intercepts its assigned attacker."""
    reward_approach: float = 10.0
    """alpha_3, times the decrease of the distance to the assigned attacker."""
    reward_collision: float = -0.03
    """alpha_4, per other live defender within the safety distance."""
    reward_proximity: float = 0.0
    """Beyond the paper (0: its reward): per other live defender within
    ``proximity_margin * safety_distance``, times ``1 - d / (proximity_margin * d_safe)``, a
    penalty that ramps up before a collision instead of starting at it."""
    proximity_margin: float = 2.0
    """The proximity term's reach, in safety distances (the planner's avoidance zone)."""

    def validate(self, n_defenders: int, n_attackers: int) -> None:
        """Raise ValueError naming the field for anything the game cannot be played with."""
        if not isinstance(n_defenders, int) or n_defenders < 1:
            raise ValueError(f"n_defenders must be an integer >= 1, got {n_defenders!r}")
        if not isinstance(n_attackers, int) or n_attackers < 1:
            raise ValueError(f"n_attackers must be an integer >= 1, got {n_attackers!r}")
        for name in (
            "radius", "attacker_speed", "speed_scale", "dt", "capture_radius",
            "perimeter_tolerance", "safety_distance", "proximity_margin", "wind_reference_height",
            "wind_roughness", "wind_length_scale", "obs_far_distance",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("wind_reference_speed", "wind_drag", "wind_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("obs_noise_position", "obs_noise_angle_deg", "wind_gust_speed",
                     "wind_gust_rate"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        for name in ("actuator_tau_scale", "wind_gust_duration"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not isinstance(self.action_repeat, int) or self.action_repeat < 1:
            raise ValueError(f"action_repeat must be an integer >= 1, got {self.action_repeat!r}")
        if not (isinstance(self.action_drop_rate, (int, float))
                and 0 <= self.action_drop_rate <= 1):
            raise ValueError(f"action_drop_rate must be in [0, 1], got {self.action_drop_rate!r}")
        if not isinstance(self.obs_latency, int) or self.obs_latency < 0:
            raise ValueError(f"obs_latency must be an integer >= 0, got {self.obs_latency!r}")
        if self.defender_loss_step is not None and (
            not isinstance(self.defender_loss_step, int) or self.defender_loss_step < 0
        ):
            raise ValueError(
                f"defender_loss_step must be None or an integer >= 0, got "
                f"{self.defender_loss_step!r}"
            )
        if self.defender_loss_index is not None and not (
            isinstance(self.defender_loss_index, int) and 0 <= self.defender_loss_index < n_defenders
        ):
            raise ValueError(
                f"defender_loss_index must be None or an integer in 0..{n_defenders - 1}, got "
                f"{self.defender_loss_index!r}"
            )
        if not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ValueError(f"max_steps must be an integer >= 1, got {self.max_steps!r}")
        lo, hi = self.defender_spawn
        if not (0 <= lo <= hi < 1):
            raise ValueError(
                f"defender_spawn must satisfy 0 <= lo <= hi < 1 (inside the hemisphere, in "
                f"radii), got {self.defender_spawn!r}"
            )
        lo, hi = self.attacker_spawn
        if not (1 + self.perimeter_tolerance / self.radius < lo <= hi):
            raise ValueError(
                f"attacker_spawn must satisfy 1 + perimeter_tolerance/radius < lo <= hi "
                f"(outside the hemisphere, in radii), got {self.attacker_spawn!r}"
            )
        if not (0 <= self.attacker_min_elevation <= self.attacker_max_elevation <= math.pi / 2):
            raise ValueError(
                "attacker_min_elevation/attacker_max_elevation must satisfy "
                "0 <= min <= max <= pi/2"
            )
        if self.dynamics_types is not None:
            types = tuple(self.dynamics_types)
            if len(types) not in (1, n_defenders) or any(
                not (0 <= int(t) < N_TYPES) for t in types
            ):
                raise ValueError(
                    f"dynamics_types must hold 1 or n_defenders={n_defenders} integers in "
                    f"0..{N_TYPES - 1}, got {self.dynamics_types!r}"
                )

    @classmethod
    def from_kwargs(cls, **config) -> GameConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(config) - names)
        if unknown:
            raise ValueError(
                f"unknown environment config field(s) {unknown}; known fields: {sorted(names)}"
            )
        return cls(**config)


__all__ = ["GameConfig"]
