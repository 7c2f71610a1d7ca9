"""The environment and the scripted policy, built from a recipe's ``env`` section."""
from __future__ import annotations

from collections.abc import Callable

from omegaconf import OmegaConf

from emfac.recipes import RecipeError
from emfac.registry import ACTORS

_ENV_CLASS: Callable | None = None
_RULE_BASED: Callable | None = None


def set_env_class(env_cls: Callable | None, rule_based: Callable | None = None) -> None:
    """Swap the environment class (tests, other games); None restores perimeter_defense."""
    global _ENV_CLASS, _RULE_BASED
    _ENV_CLASS, _RULE_BASED = env_cls, rule_based


def env_class() -> Callable:
    if _ENV_CLASS is not None:
        return _ENV_CLASS
    from perimeter_defense import PerimeterDefenseEnv

    return PerimeterDefenseEnv


def make_env(cfg, num_envs: int, seed: int):
    kwargs = OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    try:
        return env_class()(
            cfg.env.n_defenders, n_attackers=cfg.env.n_attackers, batch_size=(num_envs,),
            seed=seed, **kwargs,
        )
    except (TypeError, ValueError) as e:
        raise RecipeError(f"recipe {cfg.recipe!r}: bad env config {kwargs}: {e}") from None


def env_info(env) -> dict:
    obs = env.full_observation_spec[("defenders", "observation")]
    act = env.full_action_spec_unbatched[("defenders", "action")]
    return {
        "n_agents": obs.shape[-2], "obs_dim": obs.shape[-1],
        "state_dim": env.full_observation_spec["state"].shape[-1],
        "action_dim": act.shape[-1], "obs_layout": getattr(env, "obs_layout", None),
        "action_spec": act, "env": env,
    }


@ACTORS.register("rule_based")
def rule_based_actor(info: dict, cfg):
    if _RULE_BASED is not None:
        cls = _RULE_BASED
    else:
        from perimeter_defense.policies import RuleBasedPolicy as cls
    return cls(info["env"], dodge=cfg.algo.dodge)
