"""The batched 3D heterogeneous perimeter-defense game as a TorchRL environment.

All state lives in tensors of shape ``(E, n, ...)`` where ``E = prod(batch_size)``; outputs are
reshaped to ``(*batch_size, n, ...)``. One ``_step`` is tensor code: no loop over agents or
environments. The only per-environment loop is the Hungarian assignment at reset
(``scipy.optimize.linear_sum_assignment`` has no batched form).

docs/environment.md describes the geometry, the dynamics table, the wind, the observation
layout with its indices, the reward, the outcome rules and the metrics. The observation and
the specs are in ``observation.py``, the attackers' plan in ``attackers.py``, the deployment
faults in ``faults.py``.

>>> env = PerimeterDefenseEnv(3, batch_size=(2,), seed=0)
>>> td = env.rollout(4, break_when_any_done=False)
>>> td["next", "defenders", "observation"].shape  # (games, steps, defenders, 9 + 3 * 2 + 3)
torch.Size([2, 4, 3, 18])
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from .attackers import AttackerPlanning
from .config import GameConfig
from .dynamics import (
    N_TYPES,
    DynamicsParams,
    direction_angles,
    heading_vector,
    steer_towards,
    update_heading,
    update_velocity,
)
from .faults import DeploymentFaults
from .nash import optimal_breach_point
from .observation import (
    ATTACKER_STATE_DIM,
    DEFENDER_STATE_DIM,
    GROUP,
    ObservationMixin,
    observation_layout,
)
from .wind import wind_increment


class PerimeterDefenseEnv(ObservationMixin, AttackerPlanning, DeploymentFaults, EnvBase):
    """Defenders (learners) against scripted Nash attackers around a hemisphere of radius R.

    Args:
        n_defenders: defenders per environment (>= 1).
        n_attackers: attackers per environment (default: as many as defenders).
        batch_size: the environments' batch shape, any number of dimensions.
        device: where every tensor lives; the step runs unchanged on CUDA.
        seed: seeds the environment's own generator (spawns, types, wind, gusts).
        **config: any field of :class:`~perimeter_defense.config.GameConfig`.

    Keys (B = batch_size, n = n_defenders, all under the group ``"defenders"`` unless rooted):
        observation (B, n, obs_dim), action (B, n, 2) in [-1, 1], reward (B, n, 1),
        done/terminated (B, n, 1), dynamics_type (B, n) int64, turn_rate (B, n, 2),
        breach_point (B, n, 3) (of the assigned attacker), intercepted (B, n, 1) (this
        defender has intercepted an attacker), collided (B, n, 1) (within the safety distance
        of another live defender this step); root: state (B, 13 n + 7 m), done, terminated,
        truncated (B, 1), and the episode's running metrics success_rate, collision_rate,
        breaches, episode_reward (B, 1), final at the step where done is set.
    """

    batch_locked = True

    def __init__(
        self,
        n_defenders: int,
        n_attackers: int | None = None,
        batch_size=(),
        device="cpu",
        seed: int | None = None,
        **config,
    ):
        cfg = GameConfig.from_kwargs(**config)
        n_attackers = n_defenders if n_attackers is None else n_attackers
        cfg.validate(n_defenders, n_attackers)
        batch_size = torch.Size(batch_size)
        super().__init__(device=device, batch_size=batch_size)
        self.cfg = cfg
        self.n_defenders = n = n_defenders
        self.n_attackers = m = n_attackers
        self.n_envs = E = int(math.prod(batch_size)) if len(batch_size) else 1
        self.obs_layout = observation_layout(n, cfg.obs_extra_target_features, cfg.obs_turn_rate)
        self.obs_dim = max(s.stop for s in self.obs_layout.values())
        self.state_dim = DEFENDER_STATE_DIM * n + ATTACKER_STATE_DIM * m
        self.params = DynamicsParams(cfg.speed_scale, device=self.device)
        if cfg.actuator_tau_scale != 1.0:
            self.params.tau = self.params.tau * cfg.actuator_tau_scale
        self._rng = torch.Generator(device=self.device)
        self._fault_rng = torch.Generator(device=self.device)  # the faults' draws only
        self._sensing = bool(cfg.obs_noise_position or cfg.obs_noise_angle_deg or cfg.obs_latency)
        self._obs_hist: torch.Tensor | None = None  # (k + 1, E, n, obs_dim), oldest first
        self._noise_columns()
        self._np_rng = np.random.default_rng()
        self._set_seed(seed)
        self._make_specs()
        self._allocate(E)

    # ------------------------------------------------------------------ specs and state
    def _allocate(self, E: int) -> None:
        n, m, dev = self.n_defenders, self.n_attackers, self.device
        z = lambda *s: torch.zeros(*s, device=dev)
        self.d_pos, self.d_vel, self.d_rate = z(E, n, 3), z(E, n, 3), z(E, n, 2)
        self.d_yaw, self.d_pitch = z(E, n), z(E, n)
        self.d_type = torch.zeros(E, n, dtype=torch.long, device=dev)
        self.d_done = torch.zeros(E, n, dtype=torch.bool, device=dev)
        self.d_spent = torch.zeros(E, n, dtype=torch.bool, device=dev)
        self.d_collided = torch.zeros(E, n, dtype=torch.bool, device=dev)
        self.d_target = torch.zeros(E, n, dtype=torch.long, device=dev)
        self.d_dist = z(E, n)
        self.d_return = z(E, n)
        self.a_pos, self.a_vel, self.a_breach = z(E, m, 3), z(E, m, 3), z(E, m, 3)
        self.a_alive = torch.zeros(E, m, dtype=torch.bool, device=dev)
        self.a_defender = torch.zeros(E, m, dtype=torch.long, device=dev)
        self.chi0 = z(E)
        self.steps = torch.zeros(E, dtype=torch.long, device=dev)
        self.n_intercepted, self.n_breached = z(E), z(E)
        self.coll_num, self.coll_den = z(E), z(E)
        self.terminated = torch.zeros(E, dtype=torch.bool, device=dev)
        # faults (docs/environment.md, "Faults")
        self.d_prev_action = z(E, n, 2)
        self.d_lost = torch.zeros(E, n, dtype=torch.bool, device=dev)
        self.loss_index = torch.zeros(E, dtype=torch.long, device=dev)
        self.gust_time = torch.full((E,), math.inf, device=dev)  # since the gust began (s)
        self.gust_dir = z(E, 2)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._rng.manual_seed(int(seed))
        self._fault_rng.manual_seed((int(seed) + 0x5EED_FA17) % (2**63))
        self._np_rng = np.random.default_rng(int(seed) % (2**63))

    # ------------------------------------------------------------------ reset
    def _uniform(self, *shape) -> torch.Tensor:
        return torch.rand(*shape, generator=self._rng, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None:
            mask = tensordict.get("_reset", None)
        if mask is None:
            idx = torch.arange(self.n_envs, device=self.device)
        else:
            idx = mask.reshape(self.n_envs).nonzero().squeeze(-1)
        if idx.numel():
            self._spawn(idx)
        return self._output(reward=None, reset_idx=idx)

    def _spawn(self, idx: torch.Tensor) -> None:
        cfg, n, m, k = self.cfg, self.n_defenders, self.n_attackers, idx.numel()
        R = cfg.radius
        # defenders: uniform direction on the upper hemisphere, uniform radius
        u = torch.randn(k, n, 3, generator=self._rng, device=self.device)
        u[..., 2] = u[..., 2].abs()
        u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        lo, hi = cfg.defender_spawn
        d_pos = u * (R * (lo + (hi - lo) * self._uniform(k, n, 1)))
        # attackers: uniform azimuth, elevation and radius within the configured bands
        az = 2 * math.pi * self._uniform(k, m)
        el = cfg.attacker_min_elevation + (
            cfg.attacker_max_elevation - cfg.attacker_min_elevation
        ) * self._uniform(k, m)
        lo, hi = cfg.attacker_spawn
        r = R * (lo + (hi - lo) * self._uniform(k, m))
        a_pos = r.unsqueeze(-1) * heading_vector(az, el)
        if cfg.dynamics_types is None:
            d_type = torch.randint(0, N_TYPES, (k, n), generator=self._rng, device=self.device)
        else:
            d_type = torch.as_tensor(cfg.dynamics_types, device=self.device).expand(k, n).clone()
        # Hungarian assignment on the Nash payoff: the defenders minimise the sum of P
        breach, payoff = optimal_breach_point(
            d_pos.unsqueeze(2), a_pos.unsqueeze(1), R, cfg.attacker_speed,
            self.params.speed[d_type].unsqueeze(2),
        )  # (k, n, m, 3), (k, n, m)
        d_target, a_defender = self._assign(payoff)
        rows = torch.arange(k, device=self.device)
        a_breach = breach[rows.unsqueeze(-1), a_defender, torch.arange(m, device=self.device)]
        to_target = a_pos[rows.unsqueeze(-1), d_target] - d_pos
        yaw, pitch = direction_angles(to_target)
        speed = self.params.speed[d_type]

        self.d_pos[idx], self.d_yaw[idx], self.d_pitch[idx] = d_pos, yaw, pitch
        self.d_vel[idx] = speed.unsqueeze(-1) * heading_vector(yaw, pitch)
        self.d_rate[idx] = 0.0
        self.d_type[idx], self.d_target[idx] = d_type, d_target
        self.d_done[idx], self.d_spent[idx], self.d_collided[idx] = False, False, False
        self.d_dist[idx] = to_target.norm(dim=-1)
        self.d_return[idx] = 0.0
        self.a_pos[idx], self.a_breach[idx], self.a_defender[idx] = a_pos, a_breach, a_defender
        self.a_vel[idx] = cfg.attacker_speed * _unit(a_breach - a_pos)
        self.a_alive[idx] = True
        self.chi0[idx] = 2 * math.pi * self._uniform(k)
        self.steps[idx] = 0
        self.n_intercepted[idx], self.n_breached[idx] = 0.0, 0.0
        self.coll_num[idx], self.coll_den[idx] = 0.0, 0.0
        self.terminated[idx] = False
        self.d_prev_action[idx] = 0.0
        self.d_lost[idx] = False
        self.gust_time[idx] = math.inf
        if cfg.defender_loss_step is not None:
            if cfg.defender_loss_index is None:
                self.loss_index[idx] = torch.randint(
                    0, n, (k,), generator=self._fault_rng, device=self.device)
            else:
                self.loss_index[idx] = cfg.defender_loss_index

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg, E, n = self.cfg, self.n_envs, self.n_defenders
        action = tensordict.get((GROUP, "action"))
        expected = (*self.batch_size, n, 2)
        if tuple(action.shape) != expected:
            raise ValueError(
                f"('defenders', 'action') must have shape {expected}, got {tuple(action.shape)}"
            )
        if not torch.isfinite(action).all():
            raise ValueError("('defenders', 'action') holds non-finite values (NaN or inf)")
        action = action.reshape(E, n, 2).to(self.device, torch.float32).clamp(-1.0, 1.0)
        if cfg.action_drop_rate > 0:  # a dropped decision holds the previous applied one
            drop = torch.rand(E, n, generator=self._fault_rng, device=self.device)
            action = torch.where((drop < cfg.action_drop_rate).unsqueeze(-1),
                                 self.d_prev_action, action)
            self.d_prev_action = action
        # action repeat: the same command for cfg.action_repeat simulation steps, the
        # rewards summed; a game or a defender that ends inside the repeat stops there
        # (every simulation step already masks what is done)
        reward, pair = self._advance(action)
        for _ in range(cfg.action_repeat - 1):
            more, pair = self._advance(action)
            reward = reward + more
        return self._output(reward=reward, pair=pair)

    def _advance(self, action: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """One simulation step of ``dt`` under ``action`` ``(E, n, 2)``: the defenders' and
        attackers' motion, the outcomes and the episode bookkeeping. Returns the defenders'
        reward ``(E, n)`` and the pair features of the new positions."""
        cfg, E, n = self.cfg, self.n_envs, self.n_defenders
        if cfg.defender_loss_step is not None:
            self._lose_defender()
        # a game truncated inside an action repeat waits for the step's end (as with
        # action_repeat 1, where the cap falls on a step boundary)
        stopped = self.terminated | (self.steps >= cfg.max_steps)
        live = ~self.d_done & ~stopped.unsqueeze(-1)  # acting this step
        p = self.params
        ty = self.d_type
        # defenders
        target_pos = self._gather_attackers(self.a_pos)
        los_yaw, los_pitch = direction_angles(target_pos - self.d_pos)
        yaw, pitch, rate = update_heading(
            p.paradigm[ty], p.omega_max[ty], p.alpha_max[ty], self.d_yaw, self.d_pitch,
            self.d_rate, action, los_yaw, los_pitch, cfg.dt,
        )
        if cfg.wind:
            noise = torch.randn(E, n, 3, generator=self._rng, device=self.device)
            w = wind_increment(
                self.d_pos, self.d_vel, self.chi0.unsqueeze(-1), p.wind_gain[ty], p.tau[ty],
                noise, cfg,
            )
            if cfg.wind_gust_speed > 0:
                # the gust adds to the air velocity W, which enters f linearly
                gust = (cfg.dt / p.tau[ty]).unsqueeze(-1) * self._gust().unsqueeze(1)
                w = w + p.wind_gain[ty].unsqueeze(-1) * gust
        else:
            w = torch.zeros_like(self.d_vel)
        vel = update_velocity(self.d_vel, yaw, pitch, p.speed[ty], p.tau[ty], w, cfg.dt)
        pos = self.d_pos + vel * cfg.dt
        on_ground = pos[..., 2] < 0
        pos[..., 2] = pos[..., 2].clamp_min(0.0)
        vel[..., 2] = torch.where(on_ground, vel[..., 2].clamp_min(0.0), vel[..., 2])
        lv = live.unsqueeze(-1)
        self.d_pos = torch.where(lv, pos, self.d_pos)
        # a done defender stops; a stopped game (inside an action repeat) is left as it was
        held = stopped.view(E, 1, 1)
        self.d_vel = torch.where(lv, vel, torch.where(held, self.d_vel, torch.zeros_like(vel)))
        self.d_yaw = torch.where(live, yaw, self.d_yaw)
        self.d_pitch = torch.where(live, pitch, self.d_pitch)
        self.d_rate = torch.where(lv, rate, torch.where(held, self.d_rate, torch.zeros_like(rate)))
        # attackers: straight at full speed to their breach point, immune to wind
        alive = self.a_alive & ~stopped.unsqueeze(-1)
        if cfg.replan_breach_point:
            self._replan(alive)
        to_b = self.a_breach - self.a_pos
        dist_b = to_b.norm(dim=-1, keepdim=True)
        stride = torch.clamp(dist_b, max=cfg.attacker_speed * cfg.dt)
        a_vel = cfg.attacker_speed * to_b / dist_b.clamp_min(1e-9)
        self.a_pos = torch.where(alive.unsqueeze(-1), self.a_pos + stride * _unit(to_b), self.a_pos)
        self.a_vel = torch.where(alive.unsqueeze(-1), a_vel,
                                 torch.where(held, self.a_vel, torch.zeros_like(a_vel)))
        # outcomes
        da = torch.cdist(self.d_pos, self.a_pos)  # (E, n, m)
        capture = (da < cfg.capture_radius) & live.unsqueeze(-1) & alive.unsqueeze(-2)
        spent = capture.any(-1)
        hit = capture.any(-2)
        a_norm = self.a_pos.norm(dim=-1)
        breach = alive & ~hit & (a_norm < cfg.radius + cfg.perimeter_tolerance)
        self.a_alive = self.a_alive & ~hit & ~breach
        own_capture = capture.gather(-1, self.d_target.unsqueeze(-1)).squeeze(-1)
        # reward of the defenders that acted
        d_now = da.gather(-1, self.d_target.unsqueeze(-1)).squeeze(-1)
        pair = self._pair_features()
        close = (pair["distance"] < cfg.safety_distance) & pair["live"] & live.unsqueeze(-1)
        # pair["live"] is the others' status at the start of the step: they acted in it
        n_close = close.sum(-1)
        reward = (
            cfg.reward_step
            + cfg.reward_capture * own_capture
            + cfg.reward_approach * (self.d_dist - d_now)
            + cfg.reward_collision * n_close
        ) * live
        if cfg.reward_proximity:  # off (the paper's reward) it costs nothing in the step
            zone = cfg.proximity_margin * cfg.safety_distance
            near = (1 - pair["distance"] / zone).clamp_min(0) * pair["live"]
            reward = reward + cfg.reward_proximity * near.sum(-1) * live
        self.d_dist = torch.where(live, d_now, self.d_dist)
        self.d_return += reward
        self.d_collided = n_close > 0
        self.d_spent |= spent
        self.d_done |= spent | ~self._gather_attackers(self.a_alive)
        # episode bookkeeping
        self.steps += (~stopped).long()
        self.n_intercepted += hit.sum(-1)
        self.n_breached += breach.sum(-1)
        self.coll_num += self.d_collided.sum(-1)
        self.coll_den += live.sum(-1)
        no_defender = self.d_done.all(-1)
        # nobody is left to intercept: the attackers still flying will breach
        self.n_breached += torch.where(no_defender, self.a_alive.sum(-1), 0).float()
        self.a_alive &= ~no_defender.unsqueeze(-1)
        self.terminated |= ~self.a_alive.any(-1)
        return reward, pair

    # ------------------------------------------------------------------ observation
    def _output(self, reward, pair=None, reset_idx=None) -> TensorDictBase:
        B, n = self.batch_size, self.n_defenders
        if pair is None:
            pair = self._pair_features()
        truncated = (self.steps >= self.cfg.max_steps) & ~self.terminated
        done = self.terminated | truncated
        agent_done = self.d_done | done.unsqueeze(-1)
        agent_term = self.d_done | self.terminated.unsqueeze(-1)

        # Copies: a later partial reset writes into the state tensors in place, and must not
        # reach back into a tensordict already handed out (the collector keeps them).
        def g(x):  # (E, n, ...) -> (*B, n, ...)
            return x.reshape(*B, n, *x.shape[2:]).clone()

        def r(x):  # (E,) -> (*B, 1)
            return x.reshape(*B, 1).clone()

        obs = self._observation(pair)  # a new tensor: no copy needed
        if self._sensing:  # the delay line's, written in place later
            obs = self._sense(obs, reset_idx).clone()
        group = {
            "observation": obs.reshape(*B, n, obs.shape[-1]),
            "dynamics_type": g(self.d_type),
            "turn_rate": g(self.d_rate),
            "breach_point": g(self._gather_attackers(self.a_breach)),
            "intercepted": g(self.d_spent.unsqueeze(-1)),
            "collided": g(self.d_collided.unsqueeze(-1)),
            "done": g(agent_done.unsqueeze(-1)),
            "terminated": g(agent_term.unsqueeze(-1)),
        }
        if reward is not None:
            group["reward"] = g(reward.unsqueeze(-1))
        out = TensorDict(
            {
                GROUP: TensorDict(group, batch_size=(*B, n), device=self.device),
                "state": self._state().reshape(*B, -1),
                "success_rate": r(self.n_intercepted / self.n_attackers),
                "collision_rate": r(self.coll_num / self.coll_den.clamp_min(1.0)),
                "breaches": r(self.n_breached),
                "episode_reward": r(self.d_return.mean(-1)),
                "done": r(done),
                "terminated": r(self.terminated),
                "truncated": r(truncated),
            },
            batch_size=B,
            device=self.device,
        )
        return out

    # ------------------------------------------------------------------ helpers for scripted play
    def steer(self, tensordict: TensorDictBase, desired: torch.Tensor) -> torch.Tensor:
        """The action (*B, n, 2) that turns every defender towards world directions ``desired``.

        Reads only the tensordict (observation, turn rate, dynamics type), so it works on any
        output of this environment. See :func:`perimeter_defense.dynamics.steer_towards`.
        """
        return steer_from_tensordict(self.params, self.obs_layout, tensordict, desired, self.cfg.dt)

    def positions(self) -> dict[str, torch.Tensor]:
        """Current positions, (*B, n, 3) and (*B, m, 3), and the per-body flags (for plots)."""
        B = self.batch_size
        return {
            "defenders": self.d_pos.reshape(*B, self.n_defenders, 3).clone(),
            "attackers": self.a_pos.reshape(*B, self.n_attackers, 3).clone(),
            "attackers_alive": self.a_alive.reshape(*B, self.n_attackers).clone(),
            "breach_points": self.a_breach.reshape(*B, self.n_attackers, 3).clone(),
            "dynamics_types": self.d_type.reshape(*B, self.n_defenders).clone(),
            "defenders_done": self.d_done.reshape(*B, self.n_defenders).clone(),
            "defenders_spent": self.d_spent.reshape(*B, self.n_defenders).clone(),
            "defenders_lost": self.d_lost.reshape(*B, self.n_defenders).clone(),
        }


def steer_from_tensordict(params, layout, tensordict, desired, dt):
    obs = tensordict.get((GROUP, "observation"))
    s, t = layout["self"], layout["target"]
    own, target = obs[..., s], obs[..., t]
    yaw, pitch = own[..., 3], own[..., 4]
    ty = tensordict.get((GROUP, "dynamics_type"))
    rate = tensordict.get((GROUP, "turn_rate"))
    los_yaw = yaw + target[..., 2]
    los_pitch = pitch + target[..., 1]
    return steer_towards(
        params.paradigm[ty], params.omega_max[ty], params.alpha_max[ty], yaw, pitch, rate,
        los_yaw, los_pitch, desired, dt,
    )


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)
