"""Other TorchRL environments served as the trainer's ``"defenders"`` group.

Each builder wraps the environment with TorchRL's own wrapper (``GymEnv``,
``PettingZooWrapper``, ``VmasEnv``) and then one chain of TorchRL transforms
(:func:`as_defenders`) that gives it the keys the trainer reads (``emfac.envs``):

* ``ActionScaling``: the policy acts in [-1, 1] (a tanh actor, TD3's noise and clipping
  all live there, as in Stable-Baselines3); the env receives ``low + (a + 1)(high - low)/2``
  (Pendulum [-2, 2], MPE's continuous actions [0, 1]);
* ``UnsqueezeTransform`` (one-agent envs): observation, reward and action get the agent
  dimension of a one-agent group;
* ``ExpandAs``: an env-level done and terminated expanded into the group, so TD targets
  bootstrap per agent (a truncation is done but not terminated: it bootstraps);
  (``DoneTransform`` does the same but declares no spec, so a ``Collector`` drops its keys);
* ``RewardSum`` and a mean over the agents (``UnaryTransform``): the root
  ``"episode_reward"``, the test reward's definition (mean over agents of the return);
* ``FlattenObservation`` where the env has no global state: ``"state"`` is every agent's
  observation, flattened (a centralised critic's input).

The agents are grouped through the wrappers' ``group_map``; ``env.n_defenders`` is the
number of agents (MPE's ``N``, VMAS's ``n_agents``; 1 for gymnasium).
"""
from __future__ import annotations

import importlib
import warnings

from omegaconf import OmegaConf
from torchrl.envs import (
    ActionScaling,
    Compose,
    ExpandAs,
    FlattenObservation,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
    UnaryTransform,
    UnsqueezeTransform,
)

from emfac.errors import RecipeError

GROUP = "defenders"


def _agent_mean(r):
    """``(E, n, 1)`` per-agent returns -> ``(E, 1)``, their mean."""
    return r.mean(-2)


def as_defenders(env, *, single_agent: bool = False, done_in_group: bool = True,
                 has_state: bool = True, max_steps: int | None = None) -> TransformedEnv:
    """``env`` with the trainer's keys (module docstring). ``single_agent``: a plain env
    with root observation/action/reward; ``done_in_group``: the env already has per-agent
    done/terminated; ``has_state``: it has a root ``"state"``; ``max_steps``: truncate
    episodes at this many steps (``StepCounter``)."""
    g = GROUP
    ts = []
    if max_steps is not None:
        ts.append(StepCounter(max_steps=int(max_steps)))
    if single_agent:
        ts += [ActionScaling(in_keys_inv=["action"]),
               UnsqueezeTransform(-2, in_keys=["observation", "reward"],
                                  out_keys=[(g, "observation"), (g, "reward")],
                                  in_keys_inv=["action"], out_keys_inv=[(g, "action")])]
    else:
        ts.append(ActionScaling(in_keys_inv=[(g, "action")]))
    if not done_in_group or max_steps is not None:
        ts += [ExpandAs(k, (g, "reward"), out_key=(g, k)) for k in ("done", "terminated")]
    ts += [RewardSum(in_keys=[(g, "reward")], out_keys=[(g, "episode_reward")]),
           UnaryTransform(in_keys=[(g, "episode_reward")], out_keys=["episode_reward"],
                          fn=_agent_mean)]
    if not has_state:
        ts.append(FlattenObservation(-2, -1, in_keys=[(g, "observation")], out_keys=["state"]))
    return TransformedEnv(env, Compose(*ts))


def _kwargs(cfg) -> dict:
    return OmegaConf.to_container(cfg.env.kwargs, resolve=True)


def _check_agents(cfg, env) -> None:
    n = env.full_observation_spec[(GROUP, "observation")].shape[-2]
    if n != cfg.env.n_defenders:
        raise RecipeError(f"recipe {cfg.recipe!r}: {cfg.env.name} task {cfg.env.task!r} has "
                          f"{n} agents, env.n_defenders is {cfg.env.n_defenders}")


def _bad(cfg, e: Exception) -> RecipeError:
    if isinstance(e, RecipeError):  # already says what went wrong
        return e
    return RecipeError(f"recipe {cfg.recipe!r}: cannot build {cfg.env.name} task "
                       f"{cfg.env.task!r} with env.kwargs {_kwargs(cfg)}: {e}")


def make_gym(cfg, num_envs: int, seed: int) -> TransformedEnv:
    """A gymnasium id (``env.task``) through ``GymEnv``, ``num_envs`` copies in a
    ``SerialEnv``, as a one-agent group; ``env.kwargs`` go to ``gymnasium.make``. The id's
    own ``TimeLimit`` truncates (Pendulum-v1: 200 steps), which is not terminal."""
    from torchrl.envs.libs.gym import GymEnv

    if cfg.env.n_defenders != 1:
        raise RecipeError(f"recipe {cfg.recipe!r}: a gym env has one agent, "
                          f"env.n_defenders is {cfg.env.n_defenders}")
    task, kwargs = cfg.env.task, _kwargs(cfg)
    try:
        base = SerialEnv(num_envs, lambda: GymEnv(task, **kwargs))
        env = as_defenders(base, single_agent=True, done_in_group=False, has_state=False)
    except Exception as e:  # noqa: BLE001 (unknown id, bad kwargs: gymnasium's own errors)
        raise _bad(cfg, e) from None
    env.set_seed(seed)
    return env


def make_mpe(cfg, num_envs: int, seed: int) -> TransformedEnv:
    """An mpe2 task (``env.task``, a module of ``mpe2`` such as ``simple_spread_v4``) with
    continuous actions through ``PettingZooWrapper`` (parallel API, the env's own
    ``state()``), ``num_envs`` copies in a ``SerialEnv``; ``env.kwargs`` go to its
    ``parallel_env`` with ``N = env.n_defenders``."""
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    from emfac.extras import require

    require("mpe2", f"env.name=mpe ({cfg.recipe})")

    kwargs = {"continuous_actions": True, **_kwargs(cfg), "N": int(cfg.env.n_defenders)}

    def one():
        module = importlib.import_module(f"mpe2.{cfg.env.task}")
        pz = module.parallel_env(**kwargs)
        with warnings.catch_warnings():  # one per copy, about a version torchrl was tested on
            warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
            return PettingZooWrapper(pz, group_map={GROUP: list(pz.possible_agents)},
                                     return_state=True, categorical_actions=False)

    try:
        env = as_defenders(SerialEnv(num_envs, one))
    except Exception as e:  # noqa: BLE001 (unknown task, bad kwargs)
        raise _bad(cfg, e) from None
    _check_agents(cfg, env)
    env.set_seed(seed)
    return env


def make_vmas(cfg, num_envs: int, seed: int) -> TransformedEnv:
    """A VMAS scenario (``env.task``) through ``VmasEnv`` (natively batched, continuous
    actions), ``n_agents = env.n_defenders``; ``env.kwargs`` go to the scenario, except
    ``max_steps``: episodes are truncated by TorchRL's ``StepCounter`` (VMAS's own
    ``max_steps`` would mark the time limit as terminated)."""
    from torchrl.envs.libs.vmas import VmasEnv

    from emfac.extras import require

    require("vmas", f"env.name=vmas ({cfg.recipe})")

    kwargs = _kwargs(cfg)
    max_steps = kwargs.pop("max_steps", None)
    n = int(cfg.env.n_defenders)
    try:
        base = VmasEnv(cfg.env.task, num_envs=num_envs, continuous_actions=True, seed=seed,
                       n_agents=n, group_map={GROUP: [f"agent_{i}" for i in range(n)]},
                       **kwargs)
        env = as_defenders(base, done_in_group=False, has_state=False, max_steps=max_steps)
    except Exception as e:  # noqa: BLE001 (unknown scenario, bad kwargs)
        raise _bad(cfg, e) from None
    _check_agents(cfg, env)
    env.set_seed(seed)
    return env


BUILDERS = {"gym": make_gym, "mpe": make_mpe, "vmas": make_vmas}
