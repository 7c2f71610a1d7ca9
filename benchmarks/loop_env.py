"""The environment's step written the plain way: a Python loop over environments and agents.

It exists only as the benchmark's baseline (``make bench`` prints the tensor step's speed next
to it); it follows the same rules as :class:`perimeter_defense.PerimeterDefenseEnv` (heading
update, autopilot, wind, attackers, captures, breaches, collisions, reward and the paper's
observation) on NumPy arrays of one environment at a time.
"""

from __future__ import annotations

import math

import numpy as np
from perimeter_defense.dynamics import ACCELERATION, MISSILE, VELOCITY, dynamics_table


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


class LoopEnv:
    def __init__(self, env):
        """Copy the state of a reset tensor environment ``env`` (flattened batch E)."""
        c = env.cfg
        self.cfg, self.n, self.m = c, env.n_defenders, env.n_attackers
        self.table = dynamics_table()
        g = lambda x: x.detach().cpu().numpy().astype(np.float64).copy()
        self.d_pos, self.d_vel, self.d_rate = g(env.d_pos), g(env.d_vel), g(env.d_rate)
        self.d_yaw, self.d_pitch, self.d_dist = g(env.d_yaw), g(env.d_pitch), g(env.d_dist)
        self.d_type = env.d_type.cpu().numpy().copy()
        self.d_target = env.d_target.cpu().numpy().copy()
        self.d_done = env.d_done.cpu().numpy().copy()
        self.a_pos, self.a_breach = g(env.a_pos), g(env.a_breach)
        self.a_alive = env.a_alive.cpu().numpy().copy()
        self.chi0 = g(env.chi0)
        self.rng = np.random.default_rng(0)

    def step(self, action: np.ndarray):
        """action (E, n, 2) -> observation (E, n, obs_dim), reward (E, n)."""
        c, n, m = self.cfg, self.n, self.m
        E = action.shape[0]
        obs = np.zeros((E, n, 3 * n + 9))
        reward = np.zeros((E, n))
        for e in range(E):
            live = [not self.d_done[e, i] for i in range(n)]
            for i in range(n):
                if not live[i]:  # done defenders are frozen
                    self.d_vel[e, i] = 0.0
                    self.d_rate[e, i] = 0.0
                    continue
                t = self.table[self.d_type[e, i]]
                a0, a1 = np.clip(action[e, i], -1, 1)
                tgt = self.a_pos[e, self.d_target[e, i]] - self.d_pos[e, i]
                los_yaw = math.atan2(tgt[1], tgt[0])
                los_pitch = math.atan2(tgt[2], math.hypot(tgt[0], tgt[1]))
                yaw, pitch = self.d_yaw[e, i], self.d_pitch[e, i]
                if t.paradigm == VELOCITY:
                    new_yaw, new_pitch = los_yaw + a0 * math.pi, los_pitch + a1 * math.pi / 2
                else:
                    if t.paradigm == MISSILE:
                        r = np.array([a0, a1]) * t.omega_max
                    else:
                        assert t.paradigm == ACCELERATION
                        r = np.clip(self.d_rate[e, i] + np.array([a0, a1]) * t.alpha_max * c.dt,
                                    -t.omega_max, t.omega_max)
                    self.d_rate[e, i] = r
                    new_yaw, new_pitch = yaw + r[0] * c.dt, pitch + r[1] * c.dt
                yaw = _wrap(new_yaw)
                pitch = min(max(new_pitch, -math.pi / 2 + 0.05), math.pi / 2 - 0.05)
                self.d_yaw[e, i], self.d_pitch[e, i] = yaw, pitch
                head = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw),
                                 math.sin(pitch)])
                v = self.d_vel[e, i]
                p = self.d_pos[e, i]
                w = np.zeros(3)
                if c.wind:
                    h = max(p[2], 0.0)
                    u = c.wind_reference_speed * math.log1p(h / c.wind_roughness) / math.log1p(
                        c.wind_reference_height / c.wind_roughness)
                    chi = self.chi0[e] + c.wind_swirl * math.sin(p[0] / c.wind_length_scale) * \
                        math.cos(p[1] / c.wind_length_scale)
                    air = np.array([u * math.cos(chi), u * math.sin(chi), 0.0])
                    f = c.dt / t.tau * air - c.wind_drag * c.dt * np.linalg.norm(v) * v
                    w = t.wind_gain * (f + c.wind_noise * self.rng.standard_normal(3))
                v = v + w + (t.speed * head - v) / t.tau * c.dt
                p = p + v * c.dt
                if p[2] < 0:
                    p[2], v[2] = 0.0, max(v[2], 0.0)
                self.d_pos[e, i], self.d_vel[e, i] = p, v
            for j in range(m):
                if self.a_alive[e, j]:
                    to_b = self.a_breach[e, j] - self.a_pos[e, j]
                    d = np.linalg.norm(to_b)
                    if d > 1e-9:
                        self.a_pos[e, j] += to_b / d * min(d, c.attacker_speed * c.dt)
            spent = [False] * n
            hit = [False] * m
            for i in range(n):
                for j in range(m):
                    if live[i] and self.a_alive[e, j] and np.linalg.norm(
                            self.d_pos[e, i] - self.a_pos[e, j]) < c.capture_radius:
                        spent[i] = hit[j] = True
            for i in range(n):
                if not live[i]:
                    continue
                ti = self.d_target[e, i]
                d_now = np.linalg.norm(self.a_pos[e, ti] - self.d_pos[e, i])
                own = np.linalg.norm(self.a_pos[e, ti] - self.d_pos[e, i]) < c.capture_radius \
                    and self.a_alive[e, ti]
                close = sum(
                    1 for j in range(n) if j != i and live[j]
                    and np.linalg.norm(self.d_pos[e, j] - self.d_pos[e, i]) < c.safety_distance
                )
                reward[e, i] = (c.reward_step + c.reward_capture * own
                                + c.reward_approach * (self.d_dist[e, i] - d_now)
                                + c.reward_collision * close)
                self.d_dist[e, i] = d_now
            for j in range(m):
                if hit[j] or (self.a_alive[e, j]
                              and np.linalg.norm(self.a_pos[e, j]) < c.radius + c.perimeter_tolerance):
                    self.a_alive[e, j] = False
            for i in range(n):
                if spent[i] or not self.a_alive[e, self.d_target[e, i]]:
                    self.d_done[e, i] = True
            for i in range(n):
                p = self.d_pos[e, i]
                obs[e, i, 0:3] = p
                obs[e, i, 3:5] = self.d_yaw[e, i], self.d_pitch[e, i]
                obs[e, i, 5:8] = self.d_vel[e, i]
                obs[e, i, 8] = self.d_type[e, i] / 15
                k = 9
                for j in range(n):
                    if j == i:
                        continue
                    if self.d_done[e, j]:
                        obs[e, i, k:k + 3] = (c.obs_far_distance, 0.0, 0.0)
                    else:
                        dx, dy, dz = self.d_pos[e, j] - p
                        hxy = math.hypot(dx, dy)
                        obs[e, i, k:k + 3] = (
                            math.hypot(hxy, dz),
                            math.atan2(dz, hxy) - self.d_pitch[e, i],
                            _wrap(math.atan2(dy, dx) - self.d_yaw[e, i]),
                        )
                    k += 3
                dx, dy, dz = self.a_pos[e, self.d_target[e, i]] - p
                hxy = math.hypot(dx, dy)
                obs[e, i, k:k + 3] = (math.hypot(hxy, dz), math.atan2(dz, hxy) - self.d_pitch[e, i],
                                      _wrap(math.atan2(dy, dx) - self.d_yaw[e, i]))
        return obs, reward
