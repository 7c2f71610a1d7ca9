"""A reference planner: the top line that the learners are measured against.

:class:`InterceptPlanner` flies every defender onto a collision course with its assigned
attacker. Each decision it

1. predicts the attacker's straight flight (the game's attackers fly at constant speed to
   their breach point) and solves for the earliest time ``T`` at which the defender, at its
   type's speed, can be where the attacker is: the aim point is the attacker's position at
   ``T``, or the breach point when the attacker gets there first;
2. compensates the wind: the defender's own drift, its velocity minus its commanded velocity,
   is low-pass filtered, and the commanded heading is chosen so that commanded velocity plus
   drift points at the aim point;
3. bends the course away from other live defenders predicted to come within a margin of the
   safety distance over the next decision, and away from other defenders' attackers (a
   defender that touches one is spent and leaves its own attacker free);
4. turns the heading with a controller per control paradigm that knows the action is held for
   ``action_repeat`` steps: a dead-beat rate for the missile types, a rate-tracking law for the
   acceleration types (their turn rate is a state) and the exact angles for the velocity types.

Two variants read different things:

- ``privileged=True`` (recipe ``planner_<n>v<n>``) reads the simulator's state, which no
  deployed defender has: the breach point (hence the attacker's exact velocity), the global
  ``"state"`` (the other defenders' velocities) and the own turn rate;
- ``privileged=False`` (recipe ``planner_obs_<n>v<n>``) reads exactly the actor's observation
  and keeps a memory: the attacker's velocity from two successive observed positions, the own
  turn rate from two successive headings and its own last action, the others' velocities from
  their successive positions (the breach point where ``obs_extra_target_features`` puts it in
  the observation). Its score against the privileged planner's is what the paper's
  observation hides from a defender that acts well; with ``memory=False`` it is a memoryless
  law, as a feed-forward actor is.

Both use the game's constants (``dt``, ``action_repeat``, the attackers' speed, the radius) and
the dynamics table through the observed type. Neither is part of any learner.

>>> from perimeter_defense import PerimeterDefenseEnv
>>> env = PerimeterDefenseEnv(3, batch_size=(4,), seed=0, action_repeat=4)
>>> td = env.rollout(60, InterceptPlanner(env), break_when_any_done=False)
>>> td["defenders", "action"].shape
torch.Size([4, 60, 3, 2])
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .dynamics import (
    ACCELERATION,
    MAX_PITCH,
    MISSILE,
    N_TYPES,
    VELOCITY,
    direction_angles,
    heading_vector,
    wrap_angle,
)
from .env import PerimeterDefenseEnv, _unit
from .observation import DEFENDER_STATE_DIM, GROUP, OTHER_DIM, _off_diagonal


def intercept_time(rel: torch.Tensor, target_vel: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
    """The earliest ``T >= 0`` with ``|rel + target_vel T| = speed T``, inf where none.

    ``rel`` (..., 3): target minus pursuer; ``target_vel`` (..., 3); ``speed`` (...,).

    >>> intercept_time(torch.tensor([2.0, 0, 0]), torch.tensor([-1.0, 0, 0]), torch.tensor(1.0))
    tensor(1.)
    """
    a = (target_vel * target_vel).sum(-1) - speed**2
    b = 2 * (rel * target_vel).sum(-1)
    c = (rel * rel).sum(-1)
    inf = torch.full_like(c, math.inf)
    disc = b * b - 4 * a * c
    sq = disc.clamp_min(0).sqrt()
    small = a.abs() < 1e-9
    # a < 0 (the pursuer is faster): one positive root; a > 0: the smaller positive root
    r1 = (-b - sq) / (2 * a.where(~small, torch.ones_like(a)))
    r2 = (-b + sq) / (2 * a.where(~small, torch.ones_like(a)))
    lo, hi = torch.minimum(r1, r2), torch.maximum(r1, r2)
    quad = torch.where(lo >= 0, lo, torch.where(hi >= 0, hi, inf))
    quad = torch.where(disc >= 0, quad, inf)
    lin = torch.where(b < 0, -c / b.where(b != 0, -torch.ones_like(b)), inf)
    return torch.where(small, lin, quad)


class InterceptPlanner(TensorDictModuleBase):
    """Collision-course defenders for :class:`~perimeter_defense.PerimeterDefenseEnv`.

    Args:
        env: the environment (its constants, dynamics table and observation layout).
        privileged: read the simulator's state (see the module docstring) or the observation
            only.
        avoid_margin: other defenders closer than ``avoid_margin * safety_distance`` over the
            next decision bend the course away.
        drift_smoothing: the weight of the newest drift sample in the low-pass filter.

    Reads ``("defenders", "observation")`` and, when privileged, ``("defenders",
    "breach_point" | "turn_rate")`` and ``"state"``; writes ``("defenders", "action")``
    (*B, n, 2) in [-1, 1].
    """

    def __init__(self, env: PerimeterDefenseEnv, privileged: bool = True, memory: bool = True,
                 avoid_margin: float = 2.0, drift_smoothing: float = 0.5,
                 avoid_attackers: bool = True):
        super().__init__()
        self.n = env.n_defenders
        self.cfg = env.cfg
        self.params = env.params
        self.layout = env.obs_layout
        self.privileged = privileged
        self.memory = memory
        self.avoid_attackers = avoid_attackers
        self.avoid_margin = avoid_margin
        self.drift_smoothing = drift_smoothing
        self.decision_dt = env.cfg.dt * env.cfg.action_repeat
        keys = ["observation"] + (["breach_point", "turn_rate"] if privileged else [])
        self.in_keys = [(GROUP, k) for k in keys] + (["state"] if privileged else [])
        self.out_keys = [(GROUP, "action")]
        self._memory: dict[str, torch.Tensor] | None = None

    def reset_memory(self) -> None:
        """Forget the previous decision (the observation-only variant's estimates)."""
        self._memory = None

    # ------------------------------------------------------------------ what is known
    def _world(self, own, yaw, pitch, block):
        """World positions (..., k, 3) of bodies seen as (distance, rel. pitch, rel. yaw)."""
        d, p, y = block.unbind(-1)
        return own.unsqueeze(-2) + d.unsqueeze(-1) * heading_vector(
            yaw.unsqueeze(-1) + y, pitch.unsqueeze(-1) + p)

    def _remembered(self, name, now, valid_step):
        """(now - previous) / decision time where the memory holds a previous value that is
        consistent with one decision (no reset in between); None where not."""
        mem = self._memory
        if mem is None or name not in mem or mem[name].shape != now.shape:
            return None
        rate = (now - mem[name]) / self.decision_dt
        ok = rate.norm(dim=-1) <= valid_step
        return rate, ok

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg, P, L = self.cfg, self.params, self.layout
        obs = tensordict[GROUP, "observation"]
        own, yaw, pitch = obs[..., 0:3], obs[..., 3], obs[..., 4]
        vel = obs[..., 5:8]
        ty = torch.round(obs[..., 8] * (N_TYPES - 1)).long().clamp(0, N_TYPES - 1)
        paradigm, speed = P.paradigm[ty], P.speed[ty]
        omega, alpha = P.omega_max[ty], P.alpha_max[ty]
        target = obs[..., L["target"]]
        attacker = self._world(own, yaw, pitch, target.unsqueeze(-2)).squeeze(-2)
        others = obs[..., L["others"]].unflatten(-1, (self.n - 1, OTHER_DIM))
        others_pos = self._world(own, yaw, pitch, others)
        others_live = others[..., 0] < cfg.obs_far_distance - 1e-3
        memory: dict[str, torch.Tensor] = {}
        fast = 3.0 * max(cfg.attacker_speed, float(P.speed.max()))  # a jump means a reset

        # the attacker's flight
        if self.privileged or "extra" in L:  # the breach point: the state's, or observed
            breach = (tensordict[GROUP, "breach_point"] if self.privileged
                      else own + obs[..., L["extra"]][..., 0:3])
            to_b = breach - attacker
            a_vel = cfg.attacker_speed * to_b / to_b.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            t_breach = to_b.norm(dim=-1) / cfg.attacker_speed
        else:
            radial = -cfg.attacker_speed * attacker / attacker.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            seen = self._remembered("attacker", attacker, fast)
            a_vel = radial if seen is None else torch.where(seen[1].unsqueeze(-1), seen[0], radial)
            memory["attacker"] = attacker
            t_breach = _time_to_sphere(attacker, a_vel, cfg.radius)
        t = torch.minimum(intercept_time(attacker - own, a_vel, speed), t_breach)
        aim = attacker + a_vel * t.unsqueeze(-1)
        u = _unit(aim - own)

        # the other defenders over the next decision
        if self.privileged:
            state = tensordict["state"][..., : DEFENDER_STATE_DIM * self.n]
            d_state = state.unflatten(-1, (self.n, DEFENDER_STATE_DIM))
            all_vel = d_state[..., 3:6]
            # (..., n, n, 3), row i holding every defender's velocity; the env's helper cuts
            # the diagonal of the last two dims, so the 3 components go in front for it
            rows = all_vel.unsqueeze(-3).expand(*all_vel.shape[:-2], self.n, self.n, 3)
            others_vel = _off_diagonal(rows.movedim(-1, 0)).movedim(0, -1)
        else:
            seen = self._remembered("others", others_pos, fast)
            others_vel = (torch.zeros_like(others_pos) if seen is None else
                          torch.where(seen[1].unsqueeze(-1), seen[0], torch.zeros_like(others_pos)))
            memory["others"] = others_pos
        u = self._avoid(u, own, vel, others_pos, others_vel, others_live, attacker,
                        tensordict if self.privileged else None, speed)

        # the wind: commanded velocity + drift along u
        drift = vel - speed.unsqueeze(-1) * heading_vector(yaw, pitch)
        mem = self._memory
        if mem is not None and "drift" in mem and mem["drift"].shape == drift.shape:
            drift = (1 - self.drift_smoothing) * mem["drift"] + self.drift_smoothing * drift
        memory["drift"] = drift
        heading = _compensate(u, drift, speed)
        h_yaw, h_pitch = direction_angles(heading)
        h_pitch = h_pitch.clamp(-MAX_PITCH, MAX_PITCH)

        # the own turn rate
        if self.privileged:
            rate = tensordict[GROUP, "turn_rate"]
        elif "turn_rate" in L:
            rate = obs[..., L["turn_rate"]] * omega.unsqueeze(-1)
        else:
            rate = self._estimated_rate(yaw, pitch, alpha, omega)
        memory["angles"] = torch.stack((yaw, pitch), -1)

        action = self._control(paradigm, omega, alpha, yaw, pitch, rate, h_yaw, h_pitch, target)
        memory["action"] = action
        self._memory = memory if self.memory else None
        tensordict.set((GROUP, "action"), action)
        return tensordict

    def _estimated_rate(self, yaw, pitch, alpha, omega):
        """The acceleration types' turn rate at the end of the last decision: the mean rate
        over it (two successive headings) plus the second half of the last action's ramp."""
        mem = self._memory
        angles = torch.stack((yaw, pitch), -1)
        if mem is None or "angles" not in mem or mem["angles"].shape != angles.shape:
            return torch.zeros_like(angles)
        diff = torch.stack((wrap_angle(yaw - mem["angles"][..., 0]),
                            pitch - mem["angles"][..., 1]), -1)
        mean_rate = diff / self.decision_dt
        ramp = mem["action"] * (alpha * self.decision_dt / 2).unsqueeze(-1)
        om = omega.unsqueeze(-1)
        rate = torch.clamp(mean_rate + ramp, -om, om)
        # a heading jump (a reset) or the first decision: no estimate
        ok = (mean_rate.abs() <= 1.5 * om).all(-1, keepdim=True)
        return torch.where(ok, rate, torch.zeros_like(rate))

    def _avoid(self, u, own, vel, others_pos, others_vel, others_live, attacker, td, speed):
        """Bend ``u`` away from other defenders that come close over the next decision and,
        when privileged, from the other attackers."""
        horizon = self.decision_dt * 1.5
        my_next = own + speed.unsqueeze(-1) * u * horizon
        their_next = others_pos + others_vel * horizon
        sep = my_next.unsqueeze(-2) - their_next
        dist = sep.norm(dim=-1)
        zone = self.avoid_margin * self.cfg.safety_distance
        weight = ((zone - dist) / zone).clamp_min(0) * others_live
        push = (weight.unsqueeze(-1) * _unit(sep)).sum(-2)
        if td is not None and self.avoid_attackers:
            state = td["state"][..., DEFENDER_STATE_DIM * self.n:]
            a_state = state.unflatten(-1, (-1, 7))
            a_pos, a_alive = a_state[..., 0:3], a_state[..., 6] > 0.5
            gap = own.unsqueeze(-2) - a_pos.unsqueeze(-3)
            gdist = gap.norm(dim=-1)
            mine = (a_pos.unsqueeze(-3) - attacker.unsqueeze(-2)).norm(dim=-1) < 1e-3
            zone_a = 2.0 * self.cfg.capture_radius
            wa = ((zone_a - gdist) / zone_a).clamp_min(0) * (a_alive.unsqueeze(-2) & ~mine)
            push = push + (wa.unsqueeze(-1) * _unit(gap)).sum(-2)
        return _unit(u + 2.0 * push)

    def _control(self, paradigm, omega, alpha, yaw, pitch, rate, h_yaw, h_pitch, target):
        T = self.decision_dt
        err = torch.stack((wrap_angle(h_yaw - yaw), h_pitch - pitch), -1)
        om = omega.clamp_min(1e-6).unsqueeze(-1)
        missile = (err / T / om).clamp(-1, 1)
        # acceleration: a rate that closes the error in about two decisions, reached by the
        # end of this one
        wanted = torch.clamp(err / (2 * T), -om, om)
        accel = ((wanted - rate) / (alpha.clamp_min(1e-6) * T).unsqueeze(-1)).clamp(-1, 1)
        los_yaw = yaw + target[..., 2]
        los_pitch = pitch + target[..., 1]
        velocity = torch.stack((wrap_angle(h_yaw - los_yaw) / math.pi,
                                (h_pitch - los_pitch) / (math.pi / 2)), -1).clamp(-1, 1)
        p = paradigm.unsqueeze(-1)
        return torch.where(p == MISSILE, missile,
                           torch.where(p == ACCELERATION, accel,
                                       torch.where(p == VELOCITY, velocity, missile)))


def _time_to_sphere(pos, vel, radius):
    """The time at which ``pos + vel t`` first reaches ``|x| = radius`` (inf if never)."""
    b = (pos * vel).sum(-1)
    a = (vel * vel).sum(-1).clamp_min(1e-12)
    c = (pos * pos).sum(-1) - radius**2
    disc = b * b - a * c
    t = (-b - disc.clamp_min(0).sqrt()) / a
    return torch.where((disc >= 0) & (t >= 0), t, torch.full_like(t, math.inf))


def _compensate(u, drift, speed):
    """The unit heading ``h`` with ``speed h + drift`` along ``u`` (``u`` where the drift is
    too strong to cancel)."""
    ud = (u * drift).sum(-1)
    disc = ud**2 - (drift * drift).sum(-1) + speed**2
    lam = ud + disc.clamp_min(0).sqrt()
    h = _unit(lam.unsqueeze(-1) * u - drift)
    return torch.where((disc > 0).unsqueeze(-1), h, u)
