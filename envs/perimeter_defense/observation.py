"""What the game shows: the observation layout, the specs, the observation and the global state.

:class:`ObservationMixin` holds that part of :class:`PerimeterDefenseEnv` (it reads the
environment's state tensors). docs/environment.md gives the layout with its indices.
"""
from __future__ import annotations

import torch
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from .dynamics import N_TYPES, VELOCITY, direction_angles, wrap_angle

GROUP = "defenders"
SELF_DIM = 9
OTHER_DIM = 3
TARGET_DIM = 3
EXTRA_DIM = 6
TURN_RATE_DIM = 2
DEFENDER_STATE_DIM = 13
ATTACKER_STATE_DIM = 7


def observation_layout(n_defenders: int, extra: bool = False,
                       turn_rate: bool = False) -> dict[str, slice]:
    """Slices of the per-defender observation vector.

    ``self``: x, y, z, yaw, pitch, vx, vy, vz, type / 15; ``others``: (distance, relative pitch,
    relative yaw) for each other defender j != i in index order, 3 floats each; ``target``:
    (distance, relative pitch, relative yaw) of the assigned attacker; ``extra`` (only with
    ``obs_extra_target_features``): the breach point minus own position, the attacker's velocity;
    ``turn_rate`` (only with ``obs_turn_rate``): the own yaw and pitch rate over the type's
    maximum rate.

    >>> observation_layout(3, turn_rate=True)
    {'self': slice(0, 9, None), 'others': slice(9, 15, None), 'target': slice(15, 18, None), 'turn_rate': slice(18, 20, None)}
    """
    o = SELF_DIM + OTHER_DIM * (n_defenders - 1)
    layout = {
        "self": slice(0, SELF_DIM),
        "others": slice(SELF_DIM, o),
        "target": slice(o, o + TARGET_DIM),
    }
    end = o + TARGET_DIM
    if extra:
        layout["extra"] = slice(end, end + EXTRA_DIM)
        end += EXTRA_DIM
    if turn_rate:
        layout["turn_rate"] = slice(end, end + TURN_RATE_DIM)
    return layout


class ObservationMixin:
    """The specs, the observation and the state of :class:`PerimeterDefenseEnv` (E games,
    n defenders)."""

    def _make_specs(self) -> None:
        B, n, dev = self.batch_size, self.n_defenders, self.device
        group = (*B, n)

        def flag(shape):
            return Categorical(2, shape=shape, dtype=torch.bool, device=dev)

        def real(shape):
            return Unbounded(shape=shape, dtype=torch.float32, device=dev)

        self.observation_spec = Composite(
            {
                GROUP: Composite(
                    observation=real((*group, self.obs_dim)),
                    dynamics_type=Categorical(N_TYPES, shape=group, dtype=torch.int64, device=dev),
                    turn_rate=real((*group, 2)),
                    breach_point=real((*group, 3)),
                    intercepted=flag((*group, 1)),
                    collided=flag((*group, 1)),
                    shape=group,
                    device=dev,
                ),
                "state": real((*B, self.state_dim)),
                "success_rate": real((*B, 1)),
                "collision_rate": real((*B, 1)),
                "breaches": real((*B, 1)),
                "episode_reward": real((*B, 1)),
            },
            shape=B,
            device=dev,
        )
        self.action_spec = Composite(
            {
                GROUP: Composite(
                    action=Bounded(-1.0, 1.0, shape=(*group, 2), dtype=torch.float32, device=dev),
                    shape=group,
                    device=dev,
                )
            },
            shape=B,
            device=dev,
        )
        self.reward_spec = Composite(
            {GROUP: Composite(reward=real((*group, 1)), shape=group, device=dev)},
            shape=B,
            device=dev,
        )
        self.done_spec = Composite(
            {
                "done": flag((*B, 1)),
                "terminated": flag((*B, 1)),
                "truncated": flag((*B, 1)),
                GROUP: Composite(
                    done=flag((*group, 1)), terminated=flag((*group, 1)), shape=group, device=dev
                ),
            },
            shape=B,
            device=dev,
        )

    def _pair_features(self) -> dict[str, torch.Tensor]:
        """Every defender's view of the others: (E, n, n - 1), the others in index order.

        ``distance``, and ``live``, whether the other is still flying; the offsets ``x``,
        ``y``, ``z`` and ``horizontal`` from which :meth:`_pair_angles` gives the bearings.
        The coordinate differences are cut to the off-diagonal before the trigonometry, which
        is most of the step's work (bench: 2 atan2 and 2 hypot per ordered pair); the
        collisions need the distances every simulation step, the observation the angles only
        once per action (``action_repeat`` steps).
        """
        x, y, z = (_off_diagonal(c.unsqueeze(1) - c.unsqueeze(2)) for c in self.d_pos.unbind(-1))
        horizontal = torch.hypot(x, y)
        return {"distance": torch.hypot(horizontal, z), "x": x, "y": y, "z": z,
                "horizontal": horizontal, "live": self._others_of(~self.d_done)}

    def _pair_angles(self, pair: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """``(pitch, yaw)`` of the others relative to the viewer's heading, (E, n, n - 1)."""
        yaw = wrap_angle(torch.atan2(pair["y"], pair["x"]) - self.d_yaw.unsqueeze(-1))
        pitch = torch.atan2(pair["z"], pair["horizontal"]) - self.d_pitch.unsqueeze(-1)
        return pitch, yaw

    def _others_of(self, flag: torch.Tensor) -> torch.Tensor:
        """(E, n) per-defender flags -> (E, n, n - 1): row i holds the others' flags."""
        n = self.n_defenders
        return _off_diagonal(flag.unsqueeze(1).expand(-1, n, n))

    def _observation(self, pair: dict[str, torch.Tensor]) -> torch.Tensor:
        E, n, L = self.n_envs, self.n_defenders, self.obs_layout
        obs = torch.empty(E, n, self.obs_dim, device=self.device)
        own = obs[..., L["self"]]
        own[..., 0:3] = self.d_pos
        own[..., 3] = self.d_yaw
        own[..., 4] = self.d_pitch
        own[..., 5:8] = self.d_vel
        own[..., 8] = self.d_type / (N_TYPES - 1)
        if n > 1:
            others = obs[..., L["others"]].unflatten(-1, (n - 1, OTHER_DIM))
            for k, value in enumerate((pair["distance"], *self._pair_angles(pair))):
                others[..., k] = value
            if self.d_done.any():
                gone = self._others_of(self.d_done)  # status now, after this step's outcomes
                for k, fill in enumerate((self.cfg.obs_far_distance, 0.0, 0.0)):
                    others[..., k].masked_fill_(gone, fill)
        to_target = self._gather_attackers(self.a_pos) - self.d_pos
        t_yaw, t_pitch = direction_angles(to_target)
        target = obs[..., L["target"]]
        target[..., 0] = to_target.norm(dim=-1)
        target[..., 1] = t_pitch - self.d_pitch
        target[..., 2] = wrap_angle(t_yaw - self.d_yaw)
        if "extra" in L:
            extra = obs[..., L["extra"]]
            extra[..., 0:3] = self._gather_attackers(self.a_breach) - self.d_pos
            extra[..., 3:6] = self._gather_attackers(self.a_vel)
        if "turn_rate" in L:
            omega = self.params.omega_max[self.d_type].unsqueeze(-1)
            has_rate = (omega > 0) & (self.params.paradigm[self.d_type] != VELOCITY).unsqueeze(-1)
            obs[..., L["turn_rate"]] = torch.where(
                has_rate, self.d_rate / omega.clamp_min(1e-6), torch.zeros_like(self.d_rate))
        return obs

    def _state(self) -> torch.Tensor:
        E = self.n_envs
        type_feat = self.d_type.float() / (N_TYPES - 1)
        d = torch.cat(
            (self.d_pos, self.d_vel, self.d_yaw.unsqueeze(-1), self.d_pitch.unsqueeze(-1),
             type_feat.unsqueeze(-1), (~self.d_done).float().unsqueeze(-1),
             self._gather_attackers(self.a_pos) - self.d_pos), -1,
        )
        a = torch.cat((self.a_pos, self.a_vel, self.a_alive.float().unsqueeze(-1)), -1)
        return torch.cat((d.reshape(E, -1), a.reshape(E, -1)), -1)


def _off_diagonal(x: torch.Tensor) -> torch.Tensor:
    """(..., n, n) -> (..., n, n - 1): row i without its diagonal entry, others in index order."""
    n = x.shape[-1]
    lead = x.shape[:-2]
    flat = x.reshape(*lead, n * n)[..., 1:]
    return flat.reshape(*lead, n - 1, n + 1)[..., :n].reshape(*lead, n, n - 1)
