"""The TorchRL environment: specs, determinism, partial resets, dynamics, reward, outcomes."""

import math

import pytest
import torch
from perimeter_defense import GROUP, PerimeterDefenseEnv, RuleBasedPolicy, dynamics_table
from perimeter_defense.dynamics import (
    ACCELERATION,
    MISSILE,
    VELOCITY,
    DynamicsParams,
    direction_angles,
    heading_vector,
    steer_towards,
    update_heading,
    update_velocity,
)
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs


@pytest.mark.parametrize("n", [1, 2, 5, 20, 50])
@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_check_env_specs(n, batch):
    env = PerimeterDefenseEnv(n, batch_size=batch, seed=1)
    check_env_specs(env, seed=None)
    td = env.reset()
    assert td[GROUP, "observation"].shape == (*batch, n, 3 * n + 9)
    assert td["state"].shape == (*batch, 13 * n + 7 * n)
    assert td[GROUP, "dynamics_type"].dtype == torch.int64


def _rollout(seed, steps=40, **kw):
    env = PerimeterDefenseEnv(3, batch_size=(4,), seed=seed, **kw)
    torch.manual_seed(123)  # the same random actions in both runs
    return env.rollout(steps, break_when_any_done=False)


def test_same_seed_same_trajectory_different_seed_differs():
    a, b, c = _rollout(7), _rollout(7), _rollout(8)
    assert torch.equal(a["next", GROUP, "observation"], b["next", GROUP, "observation"])
    assert torch.equal(a["next", GROUP, "reward"], b["next", GROUP, "reward"])
    assert not torch.equal(a[GROUP, "observation"][:, 0], c[GROUP, "observation"][:, 0])


def test_partial_reset_leaves_other_envs_untouched():
    env = PerimeterDefenseEnv(4, batch_size=(3,), seed=0)
    td = env.reset()
    for _ in range(5):
        td = env.rand_step(td)["next"]  # rand_step returns the root with "next"
    before = td.clone()
    reset = torch.tensor([[False], [True], [False]])
    after = env.reset(before.clone().set("_reset", reset))
    for i in (0, 2):
        assert torch.equal(after[i][GROUP, "observation"], before[i][GROUP, "observation"])
        assert torch.equal(after[i]["state"], before[i]["state"])
    assert not torch.equal(after[1][GROUP, "observation"], before[1][GROUP, "observation"])
    # the reset env starts a fresh episode
    assert after[1]["breaches"].item() == 0 and after[1]["success_rate"].item() == 0


# ---------------------------------------------------------------- dynamics
def test_dynamics_table_has_16_distinct_types_over_three_paradigms():
    table = dynamics_table()
    assert [t.index for t in table] == list(range(16))
    assert {t.paradigm for t in table} == {MISSILE, ACCELERATION, VELOCITY}
    keys = {(t.name, t.speed, t.wind_gain) for t in table}
    assert len(keys) == 16


@pytest.mark.parametrize("type_index", range(16))
def test_every_type_reaches_a_fixed_point_with_a_heading_controller(type_index):
    """A proportional heading controller, wind off, brings each type within 0.05 R of a point
    that starts behind and above it (so both yaw and pitch have to turn)."""
    p = DynamicsParams()
    ty = torch.tensor([type_index])
    dt, goal = 0.05, torch.tensor([[0.5, 0.5, 0.8]])
    pos = torch.tensor([[0.0, 0.0, 0.1]])
    yaw, pitch = torch.tensor([math.pi * 0.9]), torch.tensor([-0.3])  # facing away
    rate = torch.zeros(1, 2)
    vel = p.speed[ty].unsqueeze(-1) * heading_vector(yaw, pitch)
    best = float("inf")
    for _ in range(400):
        to_goal = goal - pos
        los_yaw, los_pitch = direction_angles(to_goal)
        action = steer_towards(p.paradigm[ty], p.omega_max[ty], p.alpha_max[ty], yaw, pitch,
                               rate, los_yaw, los_pitch, to_goal, dt)
        assert action.abs().max() <= 1.0
        yaw, pitch, rate = update_heading(p.paradigm[ty], p.omega_max[ty], p.alpha_max[ty], yaw,
                                          pitch, rate, action, los_yaw, los_pitch, dt)
        vel = update_velocity(vel, yaw, pitch, p.speed[ty], p.tau[ty], torch.zeros(1, 3), dt)
        pos = pos + vel * dt
        best = min(best, (goal - pos).norm().item())
        if best < 0.05:
            break
    assert best < 0.05, f"type {type_index} got no closer than {best:.3f}"


def test_velocity_paradigm_zero_action_is_pure_pursuit():
    p = DynamicsParams()
    ty = torch.tensor([12])  # a velocity type
    assert p.paradigm[ty].item() == VELOCITY
    yaw, pitch, _ = update_heading(p.paradigm[ty], p.omega_max[ty], p.alpha_max[ty],
                                   torch.tensor([3.0]), torch.tensor([0.0]), torch.zeros(1, 2),
                                   torch.zeros(1, 2), torch.tensor([-3.0]), torch.tensor([0.2]),
                                   0.05)
    assert torch.allclose(yaw, torch.tensor([-3.0])) and torch.allclose(pitch, torch.tensor([0.2]))


# ---------------------------------------------------------------- constructed states
VELOCITY_TYPE = 12  # velocity paradigm, slow, low wind: zero action flies straight at the target


def _constructed(n=1, m=1, types=(VELOCITY_TYPE,), **kw):
    """An env whose state the test writes by hand; wind off, velocity-type defenders."""
    kw.setdefault("wind", False)
    env = PerimeterDefenseEnv(n, m, seed=0, dynamics_types=types, **kw)
    env.reset()
    return env


def _place(env, d_pos, a_pos, a_breach=None, d_target=None):
    env.d_pos = torch.tensor(d_pos, dtype=torch.float32).reshape(1, -1, 3)
    env.a_pos = torch.tensor(a_pos, dtype=torch.float32).reshape(1, -1, 3)
    env.a_breach = env.a_pos.clone() if a_breach is None else torch.tensor(
        a_breach, dtype=torch.float32).reshape(1, -1, 3)
    n = env.n_defenders
    env.d_target = (torch.zeros(1, n, dtype=torch.long) if d_target is None
                    else torch.tensor(d_target).reshape(1, n))
    to_t = env._gather_attackers(env.a_pos) - env.d_pos
    env.d_yaw, env.d_pitch = direction_angles(to_t)
    speed = env.params.speed[env.d_type]
    env.d_vel = speed.unsqueeze(-1) * heading_vector(env.d_yaw, env.d_pitch)
    env.d_dist = to_t.norm(dim=-1)


def _step(env, action=None):
    if action is None:
        action = torch.zeros(env.n_defenders, 2)
    td = TensorDict({GROUP: TensorDict({"action": action}, batch_size=(env.n_defenders,))}, [])
    return env.step(td)["next"]


def test_reward_components_against_hand_computed_values():
    """One defender flies straight at a stationary attacker (its breach point is where it is)
    with two other defenders parked within the safety distance of its end point."""
    # type 13 flies like type 12 (velocity paradigm, slow) and differs only in wind gain (off)
    env = _constructed(n=3, m=3, types=(13, VELOCITY_TYPE, VELOCITY_TYPE))
    cfg = env.cfg
    speed = env.params.speed[13].item()
    # defender 0 at (0,0,0.5) towards attacker 0 at (0.9,0,0.5) (stationary, far from capture);
    # defenders 1 and 2 are parked (speed 0) 0.06 R beside defender 0's next position
    x1 = speed * cfg.dt
    env.params.speed[VELOCITY_TYPE] = 0.0
    d_pos = [[0, 0, 0.5], [x1, 0.06, 0.5], [x1, -0.06, 0.5]]
    a_pos = [[0.9, 0, 0.5], [x1, 3.0, 0.5], [x1, -3.0, 0.5]]
    _place(env, d_pos, a_pos, d_target=[0, 1, 2])
    out = _step(env)
    reward = out[GROUP, "reward"].squeeze(-1)
    # defender 0: step cost + approach (distance shrinks by speed*dt) + 2 close neighbours
    expected0 = cfg.reward_step + cfg.reward_approach * speed * cfg.dt + 2 * cfg.reward_collision
    # defenders 1 and 2 do not move; each has defender 0 within 0.06 R and each other at 0.12
    expected12 = cfg.reward_step + cfg.reward_collision
    assert reward[0].item() == pytest.approx(expected0, abs=1e-5)
    assert reward[1].item() == pytest.approx(expected12, abs=1e-5)
    assert reward[2].item() == pytest.approx(expected12, abs=1e-5)
    assert out[GROUP, "collided"].squeeze(-1).tolist() == [True, True, True]


def test_proximity_term_against_hand_computed_values():
    """reward_proximity: parked defenders 0.15 R and 0.3 R from defender 0, zone 2 d_safe =
    0.2 R: only the first counts, with weight 1 - 0.15 / 0.2 = 0.25; no one collides."""
    def rewards(**kw):
        env = _constructed(n=3, m=3, types=(VELOCITY_TYPE,) * 3, **kw)
        env.params.speed[VELOCITY_TYPE] = 0.0
        d_pos = [[0, 0, 0.5], [0, 0.15, 0.5], [0, -0.3, 0.5]]
        a_pos = [[0.9, 0, 0.5], [0, 3.0, 0.5], [0, -3.0, 0.5]]
        _place(env, d_pos, a_pos, d_target=[0, 1, 2])
        return _step(env)[GROUP, "reward"].squeeze(-1)

    paper, shaped = rewards(), rewards(reward_proximity=-0.3)
    near = 1 - 0.15 / 0.2
    assert (shaped - paper).tolist() == pytest.approx([-0.3 * near, -0.3 * near, 0.0], abs=1e-5)
    # the reach is a setting: at 4 d_safe (0.4 R) the 0.3 R pair counts too
    wide = rewards(reward_proximity=-0.3, proximity_margin=4.0)
    assert (wide - paper).tolist() == pytest.approx(
        [-0.3 * ((1 - 0.15 / 0.4) + (1 - 0.3 / 0.4)), -0.3 * (1 - 0.15 / 0.4),
         -0.3 * (1 - 0.3 / 0.4)], abs=1e-5)


def test_constructed_capture_is_counted_once_with_its_bonus():
    env = _constructed(n=1, m=2)
    cfg = env.cfg
    # the attacker 0.11 R ahead: one step of 0.015 R brings it inside the 0.1 R capture radius
    _place(env, [[0, 0, 0.5]], [[0.11, 0, 0.5], [0, 2.5, 0.5]],
            a_breach=[[0.11, 0, 0.5], [0, 1.0, 0.0]])
    out = _step(env)
    speed = env.params.speed[VELOCITY_TYPE].item()
    r = out[GROUP, "reward"].item()
    assert r == pytest.approx(cfg.reward_step + cfg.reward_capture
                              + cfg.reward_approach * speed * cfg.dt, abs=1e-5)
    assert out[GROUP, "intercepted"].item() and out[GROUP, "done"].item()
    assert out["success_rate"].item() == pytest.approx(0.5)
    # the only defender is spent: the other attacker is counted as a breach, episode over
    assert out["terminated"].item() and out["breaches"].item() == 1
    again = _step(env)
    assert again["success_rate"].item() == pytest.approx(0.5)
    assert again["breaches"].item() == 1 and again[GROUP, "reward"].item() == 0.0


def test_constructed_breach_is_counted_once():
    env = _constructed(n=2, m=2)
    # attacker 0 one step from the perimeter; attacker 1 far; defenders far from both
    _place(env, [[0, 0, 0.1], [0.1, 0.3, 0.1]], [[0, -1.03, 0.0], [3.0, 0, 0.5]],
            a_breach=[[0, -1.0, 0.0], [1.0, 0, 0.0]], d_target=[0, 1])
    out = _step(env)
    assert out["breaches"].item() == 1 and out["success_rate"].item() == 0
    assert out[GROUP, "done"].squeeze(-1).tolist() == [True, False]  # its target is gone
    assert not out["done"].item()
    out = _step(env)
    assert out["breaches"].item() == 1


def test_constructed_collision_rate():
    env = _constructed(n=3, m=3)
    # defenders 0 and 1 are 0.05 R apart, defender 2 far; none moves (speed 0)
    env.params.speed[:] = 0.0
    _place(env, [[0, 0, 0.5], [0.05, 0, 0.5], [0, 0.5, 0.5]],
            [[0, 3.0, 0.5], [0, -3.0, 0.5], [3.0, 0, 0.5]], d_target=[0, 1, 2])
    env.d_vel[:] = 0.0
    out = _step(env)
    assert out[GROUP, "collided"].squeeze(-1).tolist() == [True, True, False]
    assert out["collision_rate"].item() == pytest.approx(2 / 3)
    out = _step(env)
    assert out["collision_rate"].item() == pytest.approx(4 / 6)


def test_rule_based_defender_wins_some_and_loses_some():
    env = PerimeterDefenseEnv(5, batch_size=(32,), seed=3)
    r = env.rollout(env.cfg.max_steps, RuleBasedPolicy(env), break_when_any_done=False)
    done = r["next", "done"].squeeze(-1)
    first = done.float().argmax(1)
    assert 100 <= first.float().median() <= 200 and (first > 50).all()  # episode lengths
    success = r["next", "success_rate"][done]
    assert 0.1 < success.mean() < 0.9


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"n_defenders": 0}, "n_defenders"),
        ({"n_defenders": 2, "radius": 0.0}, "radius"),
        ({"n_defenders": 2, "attacker_speed": -1.0}, "attacker_speed"),
        ({"n_defenders": 2, "speed_scale": float("nan")}, "speed_scale"),
        ({"n_defenders": 2, "attacker_spawn": (0.5, 3.0)}, "attacker_spawn"),
        ({"n_defenders": 2, "defender_spawn": (0.2, 1.5)}, "defender_spawn"),
        ({"n_defenders": 2, "dynamics_types": (3, 16)}, "dynamics_types"),
        ({"n_defenders": 2, "no_such_field": 1}, "no_such_field"),
    ],
)
def test_bad_config_raises_clear_error(kwargs, field):
    with pytest.raises(ValueError, match=field):
        PerimeterDefenseEnv(**kwargs)


def test_bad_actions_raise_clear_errors():
    env = PerimeterDefenseEnv(3, batch_size=(2,), seed=0)
    td = env.reset()
    td.set((GROUP, "action"), torch.zeros(2, 3, 3))
    with pytest.raises(ValueError, match="shape"):
        env.step(td)
    bad = torch.zeros(2, 3, 2)
    bad[1, 2, 0] = float("nan")
    td.set((GROUP, "action"), bad)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(td)


def test_tensor_step_matches_the_plain_loop_reference():
    """The benchmark's per-environment, per-agent loop (float64, written separately) and the
    batched step agree on observation and reward, step after step, for every type."""
    import numpy as np

    from benchmarks.loop_env import LoopEnv

    env = PerimeterDefenseEnv(6, batch_size=(4,), seed=11, wind=False)
    env.reset()
    loop = LoopEnv(env)
    rng = np.random.default_rng(0)
    for t in range(60):
        action = rng.uniform(-1, 1, (4, 6, 2)).astype(np.float32)
        td = TensorDict({GROUP: TensorDict({"action": torch.from_numpy(action)}, [4, 6])}, [4])
        out = env.step(td)["next"]
        obs, reward = loop.step(action.astype(np.float64))
        if out["done"].any():
            break
        np.testing.assert_allclose(out[GROUP, "observation"].numpy(), obs, atol=2e-3)
        np.testing.assert_allclose(out[GROUP, "reward"].squeeze(-1).numpy(), reward, atol=2e-3)
    assert t > 30


def test_extra_target_features_switch():
    env = PerimeterDefenseEnv(3, batch_size=(2,), seed=0, obs_extra_target_features=True)
    check_env_specs(env, seed=None)
    td = env.reset()
    obs = td[GROUP, "observation"]
    assert obs.shape == (2, 3, 3 * 3 + 15)
    extra = obs[..., env.obs_layout["extra"]]
    own = obs[..., 0:3]
    assert torch.allclose(extra[..., 0:3], td[GROUP, "breach_point"] - own, atol=1e-6)
    assert torch.allclose(extra[..., 3:6].norm(dim=-1), torch.full((2, 3), env.cfg.attacker_speed))


def test_turn_rate_switch_carries_the_rate_over_omega_max():
    from perimeter_defense.dynamics import dynamics_table

    types = (8, 0, 12)  # acceleration, missile, velocity
    env = PerimeterDefenseEnv(3, batch_size=(2,), seed=0, obs_turn_rate=True,
                              obs_extra_target_features=True, dynamics_types=types)
    check_env_specs(env, seed=None)
    td = env.reset()
    assert td[GROUP, "observation"].shape == (2, 3, 3 * 3 + 17)
    for _ in range(6):
        td[GROUP, "action"] = torch.tensor([[0.7, -0.4]]).expand(2, 3, 2).clone()
        td = env.step(td)["next"]
    rate = td[GROUP, "observation"][..., env.obs_layout["turn_rate"]]
    omega = torch.tensor([dynamics_table()[t].omega_max for t in types])
    expected = td[GROUP, "turn_rate"] / omega.view(1, 3, 1)
    assert torch.allclose(rate[:, :2], expected[:, :2], atol=1e-6)
    assert rate[:, 0].abs().max() > 0.1  # the acceleration type has spun up
    assert (rate[:, 2] == 0).all()  # a velocity type has no rate state
    assert rate.abs().max() <= 1 + 1e-6


def test_attackers_ignore_the_wind_and_replanning_moves_the_breach_point():
    def attackers(**kw):
        env = PerimeterDefenseEnv(3, batch_size=(2,), seed=4, **kw)
        td = env.reset()
        out = []
        for _ in range(15):
            td.set((GROUP, "action"), torch.zeros(2, 3, 2))
            td = env.step(td)["next"]
            out.append(env.positions()["attackers"])
        return torch.stack(out), td

    calm, _ = attackers(wind=False)
    windy, _ = attackers(wind=True, wind_reference_speed=0.5)
    assert torch.equal(calm, windy)
    _, fixed = attackers(replan_breach_point=False)
    _, replanned = attackers(replan_breach_point=True)
    assert not torch.allclose(fixed[GROUP, "breach_point"], replanned[GROUP, "breach_point"])


def test_outputs_survive_the_automatic_partial_reset():
    """What a step hands out is not a view of the state that the next reset overwrites:
    at every episode end, terminated or truncated is set and the outcomes add up."""
    env = PerimeterDefenseEnv(5, batch_size=(16,), seed=0)
    r = env.rollout(300, RuleBasedPolicy(env), break_when_any_done=False)
    nxt = r["next"]
    done = nxt["done"].squeeze(-1)
    assert done.sum() >= 16
    term, trunc = nxt["terminated"].squeeze(-1), nxt["truncated"].squeeze(-1)
    assert torch.equal(done, term | trunc)
    ended = done & term
    intercepted = nxt["success_rate"].squeeze(-1)[ended] * env.n_attackers
    breaches = nxt["breaches"].squeeze(-1)[ended]
    assert torch.allclose(intercepted + breaches, torch.full_like(breaches, env.n_attackers))
    # every defender is done when the episode terminates
    assert nxt[GROUP, "done"].squeeze(-1)[ended].all()


def test_action_repeat_is_k_plain_steps_with_summed_reward():
    """action_repeat=k: one step equals k steps of a twin environment (same seed) under the
    same action, with the rewards summed; the episode cap still counts simulation steps."""
    k = 3
    rep = PerimeterDefenseEnv(3, batch_size=(4,), seed=5, action_repeat=k, max_steps=20)
    ref = PerimeterDefenseEnv(3, batch_size=(4,), seed=5, max_steps=20)
    rep.reset()
    ref.reset()
    g = torch.Generator().manual_seed(0)
    for step in range(7):  # 21 simulation steps: the cap (20) falls inside the last repeat
        action = torch.rand(4, 3, 2, generator=g) * 2 - 1
        td = TensorDict({GROUP: TensorDict({"action": action}, [4, 3])}, [4])
        out = rep.step(td.clone())["next"]
        total = torch.zeros(4, 3, 1)
        for _ in range(k):
            nxt = ref.step(td.clone())["next"]
            total += nxt[GROUP, "reward"]
            if nxt["done"].all():
                break
        torch.testing.assert_close(out[GROUP, "reward"], total)
        torch.testing.assert_close(out[GROUP, "observation"], nxt[GROUP, "observation"])
        torch.testing.assert_close(out["state"], nxt["state"])
        assert torch.equal(out["done"], nxt["done"])
        if out["done"].all():
            break
    assert step == 6 and bool(out["truncated"].any())
