"""The environment and the scripted policy, built from a recipe's ``env`` section.

``ENVS`` is the one table of environments a recipe can name (``env.name``). Every entry
builds a batched TorchRL env, batch ``(num_envs,)``, that serves its agents as one
``"defenders"`` group, the keys the trainer reads:

    ("defenders", "observation")  (E, n, obs_dim)
    ("defenders", "action")       (E, n, act_dim), bounded in [-1, 1]
    ("defenders", "reward")       (E, n, 1)
    ("defenders", "done"), ("defenders", "terminated")  (E, n, 1)
    "state"                       (E, state_dim), the centralised critics' input
    "episode_reward"              (E, 1), the agents' mean episode return so far
    "done", "terminated"          (E, 1)

Everything else is optional: the episode outcomes ``success_rate``, ``collision_rate``
and ``breaches`` (read where the env's observation spec has them), ``obs_layout`` and
the dynamics types (the perimeter-defense game's, for mtmfac and emfac), and a scripted
reference policy (``rule_based``). This module imports no torch: recipes are checked
against ``ENVS`` before torch is loaded.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from omegaconf import OmegaConf

from emfac.errors import RecipeError

_ENV_CLASS: Callable | None = None
_RULE_BASED: Callable | None = None


@dataclass(frozen=True)
class EnvEntry:
    """One environment a recipe can name.

    build: ``(cfg, num_envs, seed, device) -> EnvBase`` with the keys of the module docstring,
        its tensors on ``device``.
    rule_based: ``() -> policy class`` taking ``(env, dodge=...)``, the scripted reference
        evaluated beside every learner; None where the environment has none.
    """

    build: Callable
    rule_based: Callable | None = None
    doc: str = ""


def set_env_class(env_cls: Callable | None, rule_based: Callable | None = None) -> None:
    """Swap the perimeter-defense class (tests, variants of the game); None restores it."""
    global _ENV_CLASS, _RULE_BASED
    _ENV_CLASS, _RULE_BASED = env_cls, rule_based


def env_class() -> Callable:
    if _ENV_CLASS is not None:
        return _ENV_CLASS
    from perimeter_defense import PerimeterDefenseEnv

    return PerimeterDefenseEnv


def _perimeter_defense(cfg, num_envs: int, seed: int, device="cpu"):
    kwargs = OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    try:
        return env_class()(
            cfg.env.n_defenders, n_attackers=cfg.env.n_attackers, batch_size=(num_envs,),
            seed=seed, device=device, **kwargs,
        )
    except (TypeError, ValueError) as e:
        raise RecipeError(f"recipe {cfg.recipe!r}: bad env config {kwargs}: {e}") from None


def _perimeter_defense_rule_based():
    if _RULE_BASED is not None:
        return _RULE_BASED
    from perimeter_defense.policies import RuleBasedPolicy

    return RuleBasedPolicy


def _torchrl_env(family: str) -> Callable:
    def build(cfg, num_envs: int, seed: int, device="cpu"):
        from emfac import torchrl_envs

        env = torchrl_envs.BUILDERS[family](cfg, num_envs, seed)
        return env if str(device) == "cpu" else env.to(device)

    return build


ENVS: dict[str, EnvEntry] = {
    "perimeter_defense": EnvEntry(
        _perimeter_defense, rule_based=_perimeter_defense_rule_based,
        doc="the paper's game (envs/perimeter_defense): env.n_defenders, env.kwargs"),
    "gym": EnvEntry(
        _torchrl_env("gym"),
        doc="a gymnasium id (env.task, e.g. Pendulum-v1) through GymEnv, one agent"),
    "mpe": EnvEntry(
        _torchrl_env("mpe"),
        doc="an mpe2 task (env.task, e.g. simple_spread_v4) through PettingZooWrapper"),
    "vmas": EnvEntry(
        _torchrl_env("vmas"),
        doc="a VMAS scenario (env.task, e.g. navigation) through VmasEnv"),
}


def env_entry(cfg) -> EnvEntry:
    name = cfg.env.name
    if name not in ENVS:
        raise RecipeError(
            f"recipe {cfg.recipe!r}: unknown env.name {name!r}; known: {', '.join(ENVS)}")
    return ENVS[name]


def make_env(cfg, num_envs: int, seed: int):
    """The recipe's environment, ``num_envs`` games seeded ``seed``, on ``trainer.device``."""
    return env_entry(cfg).build(cfg, num_envs, seed, device=cfg.trainer.device)


def env_info(env) -> dict:
    obs = env.full_observation_spec[("defenders", "observation")]
    act = env.full_action_spec_unbatched[("defenders", "action")]
    return {
        "n_agents": obs.shape[-2], "obs_dim": obs.shape[-1],
        "state_dim": env.full_observation_spec["state"].shape[-1],
        "action_dim": act.shape[-1], "obs_layout": getattr(env, "obs_layout", None),
        "action_spec": act, "env": env,
    }


def rule_based_actor(info: dict, cfg):
    entry = env_entry(cfg)
    if entry.rule_based is None:
        raise RecipeError(f"recipe {cfg.recipe!r}: env.name={cfg.env.name!r} has no "
                          "rule-based policy")
    return entry.rule_based()(info["env"], dodge=cfg.algo.dodge)


def _planner(info: dict, cfg, privileged: bool):
    if cfg.env.name != "perimeter_defense":
        raise RecipeError(f"recipe {cfg.recipe!r}: the planner plays the perimeter game only, "
                          f"not env.name={cfg.env.name!r}")
    from perimeter_defense.planner import InterceptPlanner

    return InterceptPlanner(info["env"], privileged=privileged,
                            memory=privileged or bool(cfg.algo.planner_memory))


def planner_actor(info: dict, cfg):
    """The privileged reference planner (reads the simulator's state; docs/learning.md)."""
    return _planner(info, cfg, privileged=True)


def planner_obs_actor(info: dict, cfg):
    """The reference planner on the actor's observation only, with a memory."""
    return _planner(info, cfg, privileged=False)
