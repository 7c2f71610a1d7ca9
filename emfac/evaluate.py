"""Deterministic evaluation on a separately seeded batched environment.

Success rate, collision rate and test reward are read from the environment's own episode
outcome fields (``success_rate``, ``collision_rate``, ``episode_reward``, ``breaches`` at
the root of ``td["next"]``) at each game's first ``done``, never recomputed here, and
averaged over ``eval.episodes`` episodes. The rule-based recipe goes through this same code.
Every environment has ``episode_reward`` (the test reward: the mean over agents of the
episode return); the other fields are reported only where the environment has them.
Where the group reports ``intercepted`` and ``dynamics_type`` (the perimeter game), the share
of defenders that intercepted is also split by control variant, ``success_<variant>``
(``perimeter_defense.dynamics.CONTROL_NAMES``): where a learner loses its duels.
"""
from __future__ import annotations

import math

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from emfac.envs import make_env

METRICS = ("success_rate", "collision_rate", "episode_reward", "breaches")
# summary name of each outcome field, and of its spread over the episodes (None: no spread)
SUMMARY = {"success_rate": ("success_rate", "success_rate_std"),
           "collision_rate": ("collision_rate", "collision_rate_std"),
           "episode_reward": ("test_reward", "test_reward_std"),
           "breaches": ("breaches", None)}


PER_AGENT = (("defenders", "intercepted"), ("defenders", "dynamics_type"))


def outcome_keys(env) -> tuple[str, ...]:
    """The outcome fields of ``METRICS`` that ``env`` reports (``episode_reward`` always)."""
    have = env.full_observation_spec.keys()
    return tuple(k for k in METRICS if k in have)


@torch.no_grad()
def evaluate(policy, cfg, episodes: int | None = None, env=None) -> dict:
    episodes = int(episodes or cfg.eval.episodes)
    num_envs = min(episodes, int(cfg.eval.num_envs))
    rounds = math.ceil(episodes / num_envs)
    if env is None:
        env = make_env(cfg, num_envs, seed=int(cfg.eval.seed))
    else:
        env.set_seed(int(cfg.eval.seed))  # the same games at every evaluation
    values = {k: [] for k in outcome_keys(env)}
    per_agent = all(k in env.full_observation_spec.keys(True) for k in PER_AGENT)
    caught, types = [], []
    lengths = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(rounds):
            td = env.reset()
            finished = torch.zeros(num_envs, dtype=torch.bool, device=env.device)
            steps = torch.zeros(num_envs, dtype=torch.long, device=env.device)
            for _t in range(int(cfg.eval.max_steps)):
                td = policy(td)
                td, td_next_root = env.step_and_maybe_reset(td)
                nxt = td["next"]
                done = nxt["done"].reshape(num_envs)
                steps += (~finished).long()
                new = done & ~finished
                if new.any():
                    for k, got in values.items():
                        got.append(nxt[k].reshape(num_envs)[new])
                    lengths.append(steps[new].clone())
                    if per_agent:
                        caught.append(nxt[PER_AGENT[0]].reshape(num_envs, -1)[new])
                        types.append(nxt[PER_AGENT[1]].reshape(num_envs, -1)[new])
                    finished |= new
                if finished.all():
                    break
                td = td_next_root
            if not finished.all():
                raise RuntimeError(
                    f"evaluation: {int((~finished).sum())} games did not end within "
                    f"eval.max_steps={cfg.eval.max_steps} steps"
                )
    cat = {k: torch.cat(v)[:episodes].double() for k, v in values.items()}
    # means first, then spreads: the order summary.json has always had
    out = {SUMMARY[k][0]: x.mean().item() for k, x in cat.items()}
    out.update({SUMMARY[k][1]: x.std(unbiased=False).item()
                for k, x in cat.items() if SUMMARY[k][1]})
    out["episode_length"] = torch.cat(lengths)[:episodes].double().mean().item()
    if per_agent:
        out.update(success_by_control(torch.cat(caught)[:episodes], torch.cat(types)[:episodes]))
    out["episodes"] = episodes
    return out


def success_by_control(intercepted: torch.Tensor, types: torch.Tensor) -> dict:
    """The share of defenders that intercepted, per control variant (``type // 4``).

    ``intercepted`` (games, n) bool and ``types`` (games, n) int64 at each game's end; a
    variant that no defender had is left out.

    >>> success_by_control(torch.tensor([[True, False, True]]), torch.tensor([[0, 9, 10]]))
    {'success_missile_agile': 1.0, 'success_acceleration': 0.5}
    """
    from perimeter_defense.dynamics import CONTROL_NAMES

    control = types // 4
    out = {}
    for c, name in enumerate(CONTROL_NAMES):
        mask = control == c
        if mask.any():
            out[f"success_{name}"] = intercepted[mask].double().mean().item()
    return out
