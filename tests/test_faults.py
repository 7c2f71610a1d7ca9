"""The fault options of GameConfig: each changes what it should and nothing else.

Every test plays a faulty environment beside a nominal twin with the same seed and the same
open-loop actions, and compares the two against the rule the option states.
"""

import math

import pytest
import torch
from perimeter_defense import GROUP, PerimeterDefenseEnv, dynamics_table


def _actions(shape, steps, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [2 * torch.rand(*shape, 2, generator=g) - 1 for _ in range(steps)]


def _play(env, actions):
    """Observation, state and positions at reset and after every step (no auto-reset)."""
    td = env.reset()
    obs, state, pos = [td[GROUP, "observation"]], [td["state"]], [env.positions()]
    for a in actions:
        td.set((GROUP, "action"), a)
        td = env.step(td)["next"]
        obs.append(td[GROUP, "observation"])
        state.append(td["state"])
        pos.append(env.positions())
    return torch.stack(obs), torch.stack(state), pos


def _columns(n):
    """Position and angle columns of the observation, written out from docs/environment.md."""
    others = [9 + 3 * k for k in range(n - 1)]
    t = 9 + 3 * (n - 1)
    pos = [0, 1, 2, *others, t]
    ang = [3, 4, *[c + 1 for c in others], *[c + 2 for c in others], t + 1, t + 2]
    yaw = [3, *[c + 2 for c in others], t + 2]
    rest = [5, 6, 7, 8]
    return pos, ang, yaw, rest


@pytest.mark.parametrize("k", [1, 3])
def test_latency_delays_the_observation_by_k_steps_and_nothing_else(k):
    n, B, T = 3, (4,), 20
    acts = _actions((*B, n), T)
    obs0, st0, _ = _play(PerimeterDefenseEnv(n, batch_size=B, seed=3), acts)
    obsk, stk, _ = _play(PerimeterDefenseEnv(n, batch_size=B, seed=3, obs_latency=k), acts)
    assert torch.equal(st0, stk)  # the game itself is untouched
    for t in range(T + 1):
        assert torch.equal(obsk[t], obs0[max(t - k, 0)]), t
    assert not torch.equal(obsk, obs0)


def test_latency_restarts_at_reset():
    env = PerimeterDefenseEnv(2, batch_size=(2,), seed=0, obs_latency=3)
    td = env.reset()
    for a in _actions((2, 2), 5):
        td.set((GROUP, "action"), a)
        td = env.step(td)["next"]
    # reset game 1 only: it shows its fresh reset observation at once; game 0 is unchanged
    mask = torch.tensor([[False], [True]])
    before = td[GROUP, "observation"].clone()
    out = env.reset(td.set("_reset", mask))
    assert torch.equal(out[GROUP, "observation"][0], before[0])
    assert torch.equal(out[GROUP, "observation"][1], env._observation(env._pair_features())[1])


def test_noise_has_the_stated_sigma_on_positions_and_angles_only():
    n, B, T = 3, (64,), 10
    sp, sa = 0.05, 3.0
    acts = _actions((*B, n), T)
    obs0, st0, _ = _play(PerimeterDefenseEnv(n, batch_size=B, seed=5), acts)
    obsn, stn, _ = _play(
        PerimeterDefenseEnv(n, batch_size=B, seed=5, obs_noise_position=sp,
                            obs_noise_angle_deg=sa), acts)
    assert torch.equal(st0, stn)
    pos, ang, yaw, rest = _columns(n)
    d = obsn - obs0
    d[..., yaw] = torch.remainder(d[..., yaw] + math.pi, 2 * math.pi) - math.pi
    # a defender that is done shows as (5, 0, 0) to the others, unperturbed
    live = obs0[..., 9::3][..., : n - 1] != 5.0
    dp = torch.cat([d[..., pos[:3]].flatten(), d[..., pos[-1]].flatten(),
                    d[..., pos[3:-1]][live].flatten()])
    assert dp.std().item() == pytest.approx(sp, rel=0.05)
    assert dp.mean().abs().item() < 0.1 * sp
    da = d[..., ang]
    assert da.std().item() == pytest.approx(math.radians(sa), rel=0.05)
    assert torch.equal(d[..., rest], torch.zeros_like(d[..., rest]))
    yaw_obs = obsn[..., yaw]
    assert (yaw_obs >= -math.pi).all() and (yaw_obs < math.pi).all()


def test_actuator_lag_scales_the_autopilot_tau():
    n, B = 4, (8,)
    acts = _actions((*B, n), 1)
    kw = {"batch_size": B, "seed": 2, "wind": False}
    obs1, _, _ = _play(PerimeterDefenseEnv(n, **kw), acts)
    obs2, _, _ = _play(PerimeterDefenseEnv(n, actuator_tau_scale=2.0, **kw), acts)
    table = dynamics_table()
    types = (obs1[0, ..., 8] * 15).round().long()
    speed = torch.tensor([table[t].speed for t in types.flatten()]).reshape(types.shape)
    tau = torch.tensor([table[t].tau for t in types.flatten()]).reshape(types.shape)
    assert torch.equal(obs1[1, ..., 3:5], obs2[1, ..., 3:5])  # the same headings
    yaw, pitch = obs2[1, ..., 3], obs2[1, ..., 4]
    v_cmd = speed.unsqueeze(-1) * torch.stack(
        (pitch.cos() * yaw.cos(), pitch.cos() * yaw.sin(), pitch.sin()), -1)
    v0 = obs1[0, ..., 5:8]
    for obs, scale in ((obs1, 1.0), (obs2, 2.0)):
        expected = v0 + (v_cmd - v0) / (scale * tau).unsqueeze(-1) * 0.05
        assert torch.allclose(obs[1, ..., 5:8], expected, atol=1e-5)


def test_gust_adds_a_horizontal_one_minus_cos_pulse():
    n, B, dt, G, D = 3, (6,), 0.05, 0.3, 0.5
    acts = _actions((*B, n), 1)
    base = {"batch_size": B, "seed": 4}
    obs0, st0, _ = _play(PerimeterDefenseEnv(n, **base), acts)
    # a zero-speed gust is no gust, bit for bit
    _, st_zero, _ = _play(PerimeterDefenseEnv(n, wind_gust_rate=1 / dt, **base), acts)
    assert torch.equal(st0, st_zero)
    # rate * dt = 1: a gust starts in every game at the first step
    obsg, _, _ = _play(PerimeterDefenseEnv(n, wind_gust_speed=G, wind_gust_rate=1 / dt,
                                           wind_gust_duration=D, **base), acts)
    dv = obsg[1, ..., 5:8] - obs0[1, ..., 5:8]
    table = dynamics_table()
    types = (obs0[0, ..., 8] * 15).round().long()
    gain = torch.tensor([table[t].wind_gain for t in types.flatten()]).reshape(types.shape)
    tau = torch.tensor([table[t].tau for t in types.flatten()]).reshape(types.shape)
    peak = G * 0.5 * (1 - math.cos(2 * math.pi * dt / D))
    assert torch.allclose(dv[..., 2], torch.zeros_like(dv[..., 2]), atol=1e-7)
    assert torch.allclose(dv[..., :2].norm(dim=-1), gain * dt / tau * peak, rtol=1e-3)
    # one direction per game: every defender of a game is pushed the same way
    direction = dv[..., :2] / dv[..., :2].norm(dim=-1, keepdim=True)
    assert torch.allclose(direction, direction[:, :1].expand_as(direction), atol=1e-3)


def test_gust_ends_after_its_duration():
    env = PerimeterDefenseEnv(2, batch_size=(3,), seed=0, wind_gust_speed=0.3,
                              wind_gust_rate=20.0, wind_gust_duration=0.2)
    env.reset()
    speeds = []
    for _ in range(4):  # 0.2 s
        speeds.append(env._gust()[:, :2].norm(dim=-1))
    assert speeds[1].min() > speeds[0].max()  # rising, then ...
    assert torch.allclose(speeds[-1], torch.zeros(3), atol=1e-6)  # ... back to zero at D


def test_dropping_every_control_step_holds_the_initial_action():
    n, B, T = 3, (4,), 15
    acts = _actions((*B, n), T)
    _, st_drop, _ = _play(PerimeterDefenseEnv(n, batch_size=B, seed=6, action_drop_rate=1.0),
                          acts)
    zeros = [torch.zeros_like(a) for a in acts]
    _, st_zero, _ = _play(PerimeterDefenseEnv(n, batch_size=B, seed=6), zeros)
    assert torch.equal(st_drop, st_zero)
    _, st_none, _ = _play(PerimeterDefenseEnv(n, batch_size=B, seed=6, action_drop_rate=0.0),
                          acts)
    _, st0, _ = _play(PerimeterDefenseEnv(n, batch_size=B, seed=6), acts)
    assert torch.equal(st_none, st0)


def test_dropped_steps_hold_the_previous_action_at_the_stated_rate():
    n, B, T, rate = 2, (256,), 4, 0.3
    env = PerimeterDefenseEnv(n, batch_size=B, seed=1, action_drop_rate=rate, wind=False)
    td = env.reset()
    held = 0
    prev = torch.zeros(*B, n, 2)
    for a in _actions((*B, n), T):
        td.set((GROUP, "action"), a)
        td = env.step(td)["next"]
        applied = env.d_prev_action
        assert torch.all(torch.isclose(applied, a).all(-1) | torch.isclose(applied, prev).all(-1))
        held += int(torch.isclose(applied, prev).all(-1).sum())
        prev = applied.clone()
    assert held / (B[0] * n * T) == pytest.approx(rate, abs=0.03)


def test_lost_defender_stops_and_the_others_fly_on():
    n, B, T, step, lost = 3, (4,), 10, 4, 1
    acts = _actions((*B, n), T)
    _, _, pos0 = _play(PerimeterDefenseEnv(n, batch_size=B, seed=7), acts)
    env = PerimeterDefenseEnv(n, batch_size=B, seed=7, defender_loss_step=step,
                              defender_loss_index=lost)
    obsl, _, posl = _play(env, acts)
    others = [i for i in range(n) if i != lost]
    for t in range(T + 1):
        d0, dl = pos0[t]["defenders"], posl[t]["defenders"]
        assert torch.equal(d0[:, others], dl[:, others]), t
        if t <= step:
            assert torch.equal(d0[:, lost], dl[:, lost])
            assert not posl[t]["defenders_lost"].any()
        else:
            assert torch.equal(dl[:, lost], posl[step]["defenders"][:, lost])  # frozen
            assert posl[t]["defenders_lost"][:, lost].all()
            assert posl[t]["defenders_done"][:, lost].all()
    # the others see it as gone: defender 0's first other block is defender 1
    assert torch.equal(obsl[-1][:, 0, 9:12], torch.tensor([5.0, 0, 0]).expand(4, 3))


def test_lost_defender_drawn_per_episode():
    env = PerimeterDefenseEnv(4, batch_size=(64,), seed=0, defender_loss_step=0)
    td = env.reset()
    td.set((GROUP, "action"), torch.zeros(64, 4, 2))
    env.step(td)
    lost = env.d_lost
    assert torch.equal(lost.sum(-1), torch.ones(64, dtype=torch.long))
    assert len(set(lost.float().argmax(-1).tolist())) == 4


@pytest.mark.parametrize("field,value", [
    ("obs_noise_position", -0.1), ("obs_latency", -1), ("obs_latency", 1.5),
    ("actuator_tau_scale", 0.0), ("action_drop_rate", 1.5), ("wind_gust_rate", -1.0),
    ("defender_loss_step", -1), ("defender_loss_index", 5),
])
def test_bad_fault_values_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        PerimeterDefenseEnv(2, **{field: value})
