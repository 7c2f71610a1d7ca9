"""Recipe loader: ``<algo>_<n>v<n>`` = base.yaml + algorithms/<algo>.yaml + scales/<n>v<n>.yaml.

``<algo>_<env>`` = base.yaml + algorithms/<algo>.yaml + envs/<env>.yaml: another environment
(``env.name``, ``emfac.envs.ENVS``) with the trainer sizes that suit it. Its ``env.kwargs``
replace base.yaml's, which are the perimeter-defense game's.

A scale file may also be a variant of a scale, ``<n>v<n>_<variant>`` (the learning ladder's
``1v1_velocity``, ``1v1_rate``): it must exist as ``scales/<n>v<n>_<variant>.yaml``.

The scale's name sets ``env.n_defenders = n``; a scale file holds only what else differs,
and a scale with no file of its own (``7v7``) is the defaults at that size. base.yaml and
the typed options of :mod:`emfac.options` (``algo.emfac``, ``algo.mean_field``) state every
default once: a recipe file that sets a key to its default is refused by the suite.

All files are merged in OmegaConf struct mode, so an algorithm or scale file, or a
``key=value`` override, that names a key base.yaml does not declare is an error naming the
key and the recipe. ``env.kwargs`` is left open: its entries go to the environment.
"""
from __future__ import annotations

import copy
import functools
import os
import re
from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from emfac.envs import ENVS
from emfac.errors import RecipeError
from emfac.options import SECTIONS, defaults

PRECISIONS = ("float32", "bfloat16")
"""The values of ``trainer.precision`` (emfac/precision.py runs them)."""
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune")
"""The values of ``trainer.compile`` besides null: ``torch.compile``'s modes (emfac/compiled.py)."""
REPLAY_OBS_DTYPES = ("float32", "float16")
"""The values of ``trainer.replay_obs_dtype``: how the replay stores observations."""

SCALE_RE = re.compile(r"^(\d+)v(\d+)(?:_([a-z]+))?$")
DEFAULT_SCALE = "5v5"


# The paper's settings where the defaults differ (docs/learning.md has why each differs), in
# the groups and the order in which the walk from the paper to the defaults takes them back
# (``paper_walk``): ``emfac train <recipe> <these>`` trains with the paper's hyperparameter
# table and networks.
PAPER_GROUPS = {
    "networks": ("algo.share_params=false", "algo.type_input=scalar"),
    "target_lag": ("trainer.tau=0.005",),
    "warm_up": ("trainer.learning_starts=2560", "trainer.init_random_frames=2560"),
    "noise": ("algo.exploration_noise=0.1", "algo.policy_noise=0.2", "algo.noise_clip=0.5"),
    "action_repeat": ("env.kwargs.action_repeat=1",),
    "turn_rate": ("env.kwargs.obs_turn_rate=false",),
    "precision": ("trainer.precision=float32",),  # the scale files from 30 per side on set
}                                                 # bfloat16
PAPER_OVERRIDES = tuple(o for group in PAPER_GROUPS.values() for o in group)
# and where an algorithm's own recipe differs from the paper
PAPER_ALGO_OVERRIDES = {
    "maddpg": ("algo.critic_input=global", "algo.action_penalty=0.0"),
    "matd3": ("algo.critic_input=global", "algo.action_penalty=0.0"),
    "haddpg": ("algo.critic_input=global", "algo.loss=ddpg_team", "algo.action_penalty=0.0"),
    "hatd3": ("algo.critic_input=global", "algo.loss=td3_team", "algo.action_penalty=0.0"),
    **{algo: ("algo.emfac.critic_own_action=high_level",)
       for algo in ("emfac", "emfac_wo_att_s", "emfac_wo_att_a", "emfac_wo_att_as")},
}


def paper_walk(algo: str) -> list[tuple[str, tuple[str, ...]]]:
    """The walk from the paper's settings to ``algo``'s defaults: ``[(step, overrides)]``,
    from ``("paper", paper_overrides(algo))`` to ``(<last group>, ())``, the recipe as it
    is. Each step gives one group of ``PAPER_GROUPS`` (then the algorithm's own,
    ``PAPER_ALGO_OVERRIDES``) the defaults' values back, in that order.

    >>> [name for name, _ in paper_walk("emfac")][:3]
    ['paper', 'networks', 'target_lag']
    >>> paper_walk("emfac")[-1]
    ('algorithm', ())
    """
    groups = [*PAPER_GROUPS.items(), ("algorithm", PAPER_ALGO_OVERRIDES.get(algo, ()))]
    groups = [(name, group) for name, group in groups if group]
    return [("paper", paper_overrides(algo))] + [
        (name, tuple(o for _, later in groups[k + 1:] for o in later))
        for k, (name, _) in enumerate(groups)]


def paper_overrides(algo: str) -> tuple[str, ...]:
    """The overrides that give ``algo``'s recipe the paper's settings back."""
    return PAPER_OVERRIDES + PAPER_ALGO_OVERRIDES.get(algo, ())


def recipes_dir() -> Path:
    env = os.environ.get("EMFAC_RECIPES")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "recipes"


def algorithms() -> list[str]:
    return sorted(p.stem for p in (recipes_dir() / "algorithms").glob("*.yaml"))


def scales() -> list[str]:
    files = [p.stem for p in (recipes_dir() / "scales").glob("*.yaml")]
    return sorted(files, key=lambda s: (int(s.split("v")[0]), s))


def environments() -> list[str]:
    """The environment files, ``recipes/envs/<env>.yaml``."""
    return sorted(p.stem for p in (recipes_dir() / "envs").glob("*.yaml"))


# the parts an environment other than the perimeter-defense game can serve: an actor on the
# raw observation, a critic on the observations, the state and the actions (the others read
# the game's observation layout, dynamics types or scripted attackers)
GENERIC_PARTS = {"actor": ("mlp",),
                 "critic_input": ("local", "global", "global_obs", "agent_global"),
                 "aux_losses": ([],)}


def generic_algorithms() -> list[str]:
    """The algorithms that run on any environment of ``emfac.envs.ENVS``."""
    base = OmegaConf.load(recipes_dir() / "base.yaml").algo
    out = []
    for a in algorithms():
        algo = OmegaConf.merge(base, OmegaConf.load(recipes_dir() / "algorithms" / f"{a}.yaml").algo)
        values = OmegaConf.to_container(algo)
        if all(values[k] in ok for k, ok in GENERIC_PARTS.items()):
            out.append(a)
    return out


def list_recipes() -> list[str]:
    return ([f"{a}_{s}" for a in algorithms() for s in scales()]
            + [f"{a}_{e}" for e in environments() for a in generic_algorithms()])


def split_name(name: str) -> tuple[str, str]:
    """``matd3_10v10`` -> (``matd3``, ``10v10``), ``itd3_pendulum`` -> (``itd3``,
    ``pendulum``); a bare algorithm gets the default scale."""
    algos = algorithms()
    if name in algos:
        return name, DEFAULT_SCALE
    for algo in sorted(algos, key=len, reverse=True):
        if name.startswith(algo + "_"):
            scale = name[len(algo) + 1:]
            if scale in environments():
                return algo, scale
            m = SCALE_RE.match(scale)
            if not m:
                raise RecipeError(
                    f"recipe {name!r}: scale {scale!r} is not of the form <n>v<n> (e.g. 5v5)"
                    " or <n>v<n>_<variant> (e.g. 1v1_velocity), nor an environment file ("
                    f"{', '.join(environments())})"
                )
            if m.group(3) and scale not in scales():
                variants = [s for s in scales() if "_" in s]
                raise RecipeError(
                    f"recipe {name!r}: no scale file {scale!r}; the variants are "
                    f"{', '.join(variants)}"
                )
            a, b = int(m.group(1)), int(m.group(2))
            if a != b or a < 1:
                raise RecipeError(
                    f"recipe {name!r}: scale {scale!r} must have the same positive number "
                    "per side (<n>v<n>)"
                )
            return algo, scale
    raise RecipeError(
        f"unknown recipe {name!r}: expected <algo>_<n>v<n> or <algo>_<env> with algo one of "
        f"{', '.join(algos)} (see `emfac recipes`)"
    )


def _load(path: Path, recipe: str, text: bytes) -> DictConfig:
    """``text``, the contents of recipe file ``path``, parsed as ``OmegaConf.load`` would."""
    try:
        return OmegaConf.create(text.decode())
    except Exception as e:  # yaml syntax
        raise RecipeError(f"recipe {recipe!r}: cannot read {path}: {e}") from e


def _merge(cfg: DictConfig, other, recipe: str, what: str) -> DictConfig:
    try:
        return OmegaConf.merge(cfg, other)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or ""
        msg = str(e).splitlines()[0]
        raise RecipeError(f"recipe {recipe!r}: bad key {key!r} in {what}: {msg}") from None


def parse_overrides(overrides: Sequence[str], recipe: str) -> DictConfig:
    for o in overrides:
        if "=" not in o or o.startswith("="):
            raise RecipeError(f"recipe {recipe!r}: override {o!r} is not key=value")
    try:
        return OmegaConf.from_dotlist(list(overrides))
    except OmegaConfBaseException as e:
        raise RecipeError(f"recipe {recipe!r}: bad override: {e}") from None


PAPER_SWITCH = "paper"


def _paper_switch(overrides: Sequence[str], algo: str, recipe: str) -> list[str]:
    """``overrides`` with ``paper=true`` replaced by :func:`paper_overrides` (placed first, so
    a key given beside it still wins) and ``paper=false`` dropped."""
    out = []
    for o in overrides:
        key, _, value = o.partition("=")
        if key != PAPER_SWITCH:
            out.append(o)
            continue
        if value.lower() not in ("true", "false"):
            raise RecipeError(f"recipe {recipe!r}: paper must be true or false, got {value!r}")
        if value.lower() == "true":
            out = [*paper_overrides(algo), *out]
    return out


def compose(name: str, overrides: Sequence[str] = ()) -> DictConfig:
    """The configuration of recipe ``name`` under ``key=value`` ``overrides``.

    ``paper=true`` among them applies the paper's settings (:func:`paper_overrides`): the
    paper's hyperparameter table, HARL's defaults where the table is silent.

    >>> cfg = compose("itd3_5v5", ["paper=true"])
    >>> cfg.trainer.tau, cfg.env.kwargs.obs_turn_rate, compose("itd3_5v5").trainer.tau
    (0.005, False, 0.05)
    """
    algo, scale = split_name(name)
    recipe = f"{algo}_{scale}"
    overrides = _paper_switch(overrides, algo, recipe)
    root = recipes_dir()
    files = (root / "base.yaml", root / "algorithms" / f"{algo}.yaml",
             root / "envs" / f"{scale}.yaml", root / "scales" / f"{scale}.yaml")
    texts = tuple(p.read_bytes() if p.exists() else None for p in files)
    # a copy of the merged files: a report composes a hundred runs of a few recipes
    cfg = copy.deepcopy(_recipe_files(files, texts, recipe))
    return apply_overrides(cfg, overrides)


@functools.lru_cache(maxsize=256)
def _recipe_files(files: tuple, texts: tuple, recipe: str) -> DictConfig:
    """The recipe's ``files`` (base.yaml, the algorithm's, the environment's, the scale's)
    merged from their contents ``texts`` (None: no such file), which are the cache's key, so
    an edited file is parsed again."""
    base, algo, env, scale = files
    base_text, algo_text, env_text, scale_text = texts
    cfg = _load(base, recipe, base_text)
    # the typed options' sections, whose defaults live in emfac/options.py alone
    for section, options in SECTIONS.items():
        cfg.algo[section] = defaults(options)
    OmegaConf.set_struct(cfg, True)
    OmegaConf.set_struct(cfg.env.kwargs, False)
    cfg = _merge(cfg, _load(algo, recipe, algo_text), recipe, f"algorithms/{algo.name}")
    if env_text is not None:
        cfg = _merge_env_file(cfg, _load(env, recipe, env_text), recipe, env.name)
    else:
        # the scale's name gives the team size; its file (if any) sets what else differs
        n = int(scale.stem.split("v")[0])
        cfg = _merge(cfg, {"env": {"n_defenders": n}}, recipe, scale.stem)
        if scale_text is not None:
            cfg = _merge(cfg, _load(scale, recipe, scale_text), recipe, f"scales/{scale.name}")
    cfg.recipe = recipe
    return cfg


def show_recipe(name: str, overrides: Sequence[str] = ()) -> str:
    """``name``'s resolved configuration, one ``key: value`` line per key, with
    ``# paper=true: <value>`` after each key that ``paper=true`` would set to another value
    (``# paper=true`` alone where the value already is the paper's).

    >>> print(show_recipe("itd3_5v5").splitlines()[0])
    recipe: itd3_5v5
    >>> [line for line in show_recipe("itd3_5v5").splitlines() if line.startswith("trainer.tau")]
    ['trainer.tau: 0.05  # paper=true: 0.005']
    """
    import yaml

    def shown(value) -> str:  # one YAML flow scalar or list, without the document end
        return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix(
            "\n...").removesuffix(" ...")

    algo, _ = split_name(name)
    cfg = flatten(OmegaConf.to_container(compose(name, overrides), resolve=True))
    paper = flatten(OmegaConf.to_container(compose(name, [*overrides, "paper=true"]),
                                           resolve=True))
    keys = {o.split("=", 1)[0] for o in paper_overrides(algo)}
    lines = []
    for key, value in cfg.items():
        text = f"{key}: {shown(value)}"
        if key in keys:
            text += "  # paper=true" + ("" if paper[key] == value else f": {shown(paper[key])}")
        lines.append(text)
    return "\n".join(lines)


def flatten(d: dict, prefix: str = "") -> dict:
    """A nested configuration as ``{"dotted.key": value}``; an empty section stays a value.

    >>> flatten({"a": {"b": 1, "c": {}}, "d": [2]})
    {'a.b': 1, 'a.c': {}, 'd': [2]}
    """
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _merge_env_file(cfg: DictConfig, env_file: DictConfig, recipe: str, name: str) -> DictConfig:
    """Merge ``envs/<name>`` (``env_file``); its ``env.kwargs`` (none: empty) replace
    base.yaml's."""
    kwargs = OmegaConf.select(env_file, "env.kwargs", default=None)
    cfg.env.kwargs = OmegaConf.create(OmegaConf.to_container(kwargs) if kwargs else {})
    OmegaConf.set_struct(cfg.env.kwargs, False)
    return _merge(cfg, env_file, recipe, f"envs/{name}")


def apply_overrides(cfg: DictConfig, overrides: Sequence[str]) -> DictConfig:
    recipe = cfg.recipe
    if overrides:
        cfg = _merge(cfg, parse_overrides(overrides, recipe), recipe, "the overrides")
    validate(cfg)
    return cfg


def validate(cfg: DictConfig) -> None:
    r = cfg.recipe

    def need(cond, msg):
        if not cond:
            raise RecipeError(f"recipe {r!r}: {msg}")

    try:
        OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    except OmegaConfBaseException as e:
        raise RecipeError(f"recipe {r!r}: {str(e).splitlines()[0]}") from None
    t = cfg.trainer
    for key in ("total_frames", "frames_per_batch", "batch_size", "buffer_size"):
        v = t[key]
        need(isinstance(v, int) and v > 0, f"trainer.{key} must be a positive integer, got {v!r}")
    need(isinstance(t.updates_per_batch, int) and t.updates_per_batch >= 0,
         "trainer.updates_per_batch must be an integer >= 0")
    need(t.precision in PRECISIONS, f"trainer.precision must be one of "
         f"{', '.join(PRECISIONS)}, got {t.precision!r}")
    need(t.compile is None or t.compile in COMPILE_MODES, f"trainer.compile must be null or "
         f"one of {', '.join(COMPILE_MODES)}, got {t.compile!r}")
    need(t.replay_obs_dtype in REPLAY_OBS_DTYPES, f"trainer.replay_obs_dtype must be one "
         f"of {', '.join(REPLAY_OBS_DTYPES)}, got {t.replay_obs_dtype!r}")
    need(isinstance(t.n_step, int) and t.n_step >= 1,
         f"trainer.n_step must be an integer >= 1, got {t.n_step!r}")
    n = cfg.env.n_defenders
    need(isinstance(n, int) and n >= 1, f"env.n_defenders must be a positive integer, got {n!r}")
    rows, most = t.agent_rows, t.batch_size * n
    need(rows is None or (isinstance(rows, int) and not isinstance(rows, bool)
                          and 0 < rows <= most and rows % n == 0),
         f"trainer.agent_rows must be null or a multiple of env.n_defenders ({n}) from {n} "
         f"to the {most} (frame, agent) rows a minibatch holds (trainer.batch_size="
         f"{t.batch_size} x {n}), got {rows!r}")
    need(isinstance(t.live_rows, bool), f"trainer.live_rows must be true or false, got "
         f"{t.live_rows!r}")
    need(not t.live_rows or cfg.algo.mask_done_agents, "trainer.live_rows=true runs the "
         "rows that the done mask keeps, and algo.mask_done_agents=false keeps every row; set "
         "algo.mask_done_agents=true or leave trainer.live_rows=false")
    need(not (t.live_rows and rows is not None), "trainer.live_rows=true and "
         "trainer.agent_rows both choose the rows; set one of them")
    E = cfg.env.num_envs
    need(isinstance(E, int) and E >= 1, f"env.num_envs must be a positive integer, got {E!r}")
    need(t.frames_per_batch % E == 0,
         f"trainer.frames_per_batch ({t.frames_per_batch}) must be a multiple of "
         f"env.num_envs ({E})")
    need(isinstance(cfg.eval.episodes, int) and cfg.eval.episodes >= 1,
         f"eval.episodes must be a positive integer, got {cfg.eval.episodes!r}")
    need(cfg.logger.backend in ("csv", "wandb"),
         f"logger.backend must be csv or wandb, got {cfg.logger.backend!r}")
    need(0 < t.tau <= 1, f"trainer.tau must be in (0, 1], got {t.tau}")
    need(isinstance(cfg.seed, int), f"seed must be an integer, got {cfg.seed!r}")
    need(cfg.algo.policy_delay >= 1, "algo.policy_delay must be >= 1")
    need(cfg.env.name in ENVS,
         f"unknown env.name {cfg.env.name!r}; known: {', '.join(ENVS)}")
    need(cfg.env.name == "perimeter_defense" or cfg.env.task,
         f"env.name={cfg.env.name} needs an env.task")
    from emfac import registry  # names only: the tables import their parts on first use

    a = cfg.algo
    for key, table, name in (("actor", registry.ACTORS, a.actor),
                             ("critic_input", registry.CRITIC_INPUTS, a.critic_input),
                             ("loss", registry.LOSSES, a.loss)):
        need(name in table, f"unknown algo.{key} {name!r}; known: {', '.join(table)}")
    need(not a.learn or a.name in registry.LEARNERS,
         f"algo.name {a.name!r} has no learner (emfac.registry.LEARNERS: "
         f"{', '.join(registry.LEARNERS)}); a scripted policy says algo.learn=false")


def load_run_config(run_dir: Path, overrides: Sequence[str] = ()) -> DictConfig:
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        raise RecipeError(f"{run_dir}: no config.yaml (not a run directory)")
    saved = OmegaConf.load(path)
    # today's defaults under the saved config: keys added since the run default sanely,
    # except the game's arguments: the saved env.kwargs are the whole game the run played
    # (a field it left out is the game's own default, whatever the recipes say now)
    cfg = compose(str(saved.recipe))
    if OmegaConf.select(saved, "env.kwargs") is not None:
        cfg.env.kwargs = {}
        OmegaConf.set_struct(cfg.env.kwargs, False)
    cfg = _merge(cfg, saved, str(saved.recipe), str(path))
    return apply_overrides(cfg, overrides)
