import json
from pathlib import Path

import pytest
from omegaconf import OmegaConf
from test_trainer_common import TINY, game  # noqa: F401

from emfac.cli import main
from emfac.recipes import RecipeError, compose, list_recipes

ALGOS = ["rule_based", "iddpg", "itd3", "maddpg", "matd3"]
SCALES = [2, 5, 10, 20, 30, 50, 100]


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("n", SCALES)
def test_every_recipe_resolves(algo, n):
    cfg = compose(f"{algo}_{n}v{n}")
    assert cfg.env.n_defenders == n
    assert cfg.algo.name == algo
    assert cfg.recipe == f"{algo}_{n}v{n}"
    assert f"{algo}_{n}v{n}" in list_recipes()


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_each_default_is_stated_once():
    """A recipe file never sets a key to its default (base.yaml's, or emfac/options.py's for
    the typed sections); a scale file never sets env.n_defenders (the scale's name does), and
    base.yaml states none of the typed options."""
    from emfac.options import SECTIONS, defaults
    from emfac.recipes import recipes_dir

    root = recipes_dir()
    base = OmegaConf.to_container(OmegaConf.load(root / "base.yaml"))
    assert not set(SECTIONS) & set(base["algo"]), "typed options restated in base.yaml"
    base["algo"].update({name: defaults(cls) for name, cls in SECTIONS.items()})
    default = _flat(base)
    restated = []
    for path in sorted(root.rglob("*.yaml")):
        if path.name == "base.yaml":
            continue
        for key, value in _flat(OmegaConf.to_container(OmegaConf.load(path)) or {}).items():
            own_kwargs = path.parent.name == "envs" and key.startswith("env.kwargs.")
            if (key in default and default[key] == value and not own_kwargs) or (
                    path.parent.name == "scales" and key == "env.n_defenders"):
                restated.append(f"{path.relative_to(root)}: {key}")
    assert not restated, restated


def test_no_network_module_reads_a_recipe():
    """emfac/modules, losses and learners take their options from the caller or from
    emfac/options.py, never from the recipe loader (docstring examples aside)."""
    import ast

    import emfac

    pkg = Path(emfac.__file__).parent
    readers = []
    for path in sorted(p for d in ("modules", "losses", "learners") for p in (pkg / d).glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n == "emfac.recipes" or n.startswith("emfac.recipes.") for n in names):
                readers.append(f"{path.relative_to(pkg)}:{node.lineno}")
    assert not readers, readers


@pytest.mark.parametrize("algo", ["maddpg", "matd3", "haddpg", "hatd3"])
def test_paper_hyperparameters_are_one_override_away(algo):
    """The paper's table (buffer, batch, gamma, learning rates, noises, networks) is the
    defaults plus PAPER_OVERRIDES; the defaults differ from it only in those keys."""
    from emfac.recipes import paper_overrides

    cfg = compose(f"{algo}_10v10", list(paper_overrides(algo)))
    t, a = cfg.trainer, cfg.algo
    assert (t.buffer_size, t.batch_size, t.gamma, t.critic_lr, t.actor_lr, t.tau) == (
        100000, 256, 0.99, 1e-3, 5e-4, 0.005)
    assert (a.exploration_noise, a.policy_noise, list(a.hidden), a.activation) == (
        0.1, 0.2, [128, 128], "relu")
    assert (a.share_params, a.type_input) == (False, "scalar")
    default = compose(f"{algo}_10v10")
    changed = {o.split("=")[0] for o in paper_overrides(algo)}
    for key in changed - {"trainer.precision"}:  # float32 up to 20 per side already
        assert OmegaConf.select(default, key) != OmegaConf.select(cfg, key), key
    assert cfg.env.kwargs.action_repeat == 1
    assert cfg.algo.critic_input == "global" and cfg.algo.action_penalty == 0
    if algo in ("haddpg", "hatd3"):  # HARL's one team critic
        assert cfg.algo.loss == ("td3_team" if algo == "hatd3" else "ddpg_team")


@pytest.mark.parametrize("algo", ["itd3", "emfac_wo_emf"])
def test_bfloat16_from_30_per_side_on_and_paper_true_keeps_float32(algo):
    for n in (5, 10, 20):
        assert compose(f"{algo}_{n}v{n}").trainer.precision == "float32"
    for n in (30, 50, 100):
        assert compose(f"{algo}_{n}v{n}").trainer.precision == "bfloat16"
        assert compose(f"{algo}_{n}v{n}", ["paper=true"]).trainer.precision == "float32"
        assert compose(f"{algo}_{n}v{n}", ["trainer.precision=float32"]).trainer.precision \
            == "float32"


@pytest.mark.parametrize("algo", ["itd3", "hatd3", "emfac"])
def test_paper_switch_is_exactly_the_paper_overrides(algo):
    from emfac.experiments.job_store import training_config
    from emfac.recipes import paper_overrides

    recipe = f"{algo}_20v20"
    spelt = OmegaConf.to_container(compose(recipe, list(paper_overrides(algo))))
    assert OmegaConf.to_container(compose(recipe, ["paper=true"])) == spelt
    assert OmegaConf.to_container(compose(recipe, ["paper=false"])) == \
        OmegaConf.to_container(compose(recipe))
    # a key beside the switch wins over the paper's value; the job store sees one job
    assert compose(recipe, ["paper=true", "trainer.tau=0.02"]).trainer.tau == 0.02
    assert training_config(recipe, ["paper=true"]) == \
        training_config(recipe, list(paper_overrides(algo)))
    with pytest.raises(RecipeError, match="paper must be true or false"):
        compose(recipe, ["paper=yes"])


def test_cli_recipes_show_marks_what_paper_true_sets(capsys):
    from emfac.recipes import paper_overrides

    assert main(["recipes", "--show", "hatd3_20v20"]) == 0
    lines = dict(line.split(": ", 1) for line in capsys.readouterr().out.splitlines())
    marked = {k for k, v in lines.items() if "# paper=true" in v}
    assert marked == {o.split("=")[0] for o in paper_overrides("hatd3")}
    assert lines["trainer.tau"] == "0.05  # paper=true: 0.005"
    assert lines["env.n_defenders"] == "20"
    assert main(["recipes", "seed=1"]) == 2


def test_overrides_apply():
    cfg = compose("matd3_10v10", ["seed=3", "trainer.total_frames=20000", "env.n_defenders=7"])
    assert (cfg.seed, cfg.trainer.total_frames, cfg.env.n_defenders) == (3, 20000, 7)


def test_a_composed_config_is_the_callers_and_an_edited_recipe_is_read_again(tmp_path,
                                                                            monkeypatch):
    import shutil

    cfg = compose("itd3_5v5")
    cfg.trainer.tau = 0.5  # what a caller does with its copy stays there
    assert compose("itd3_5v5").trainer.tau == 0.05
    recipes = tmp_path / "recipes"
    shutil.copytree(Path(__file__).parents[1] / "recipes", recipes)
    monkeypatch.setenv("EMFAC_RECIPES", str(recipes))
    scale = recipes / "scales" / "5v5.yaml"
    assert compose("itd3_5v5").trainer.total_frames == 393216
    scale.write_text(scale.read_text().replace("total_frames: 393216", "total_frames: 1024"))
    assert compose("itd3_5v5").trainer.total_frames == 1024


@pytest.mark.parametrize("name,overrides,needle", [
    ("itd3_5v5", ["trainer.totl_frames=10"], "trainer.totl_frames"),
    ("itd3_5v5", ["nope=1"], "nope"),
    ("dqn_5v5", [], "unknown recipe 'dqn_5v5'"),
    ("itd3_5x5", [], "not of the form <n>v<n>"),
    ("itd3_5v6", [], "same positive number"),
    ("itd3_5v5", ["trainer.total_frames=0"], "trainer.total_frames"),
    ("itd3_5v5", ["trainer.n_step=0"], "trainer.n_step must be an integer >= 1"),
])
def test_bad_input_is_a_clear_error(name, overrides, needle):
    with pytest.raises(RecipeError) as e:
        compose(name, overrides)
    assert needle in str(e.value)
    if name.startswith("itd3_5v5"):
        assert "itd3_5v5" in str(e.value)


@pytest.mark.parametrize("argv", [
    ["train", "itd3_5v5", "trainer.totl_frames=10"],
    ["train", "nosuchalgo_5v5"],
    ["train", "itd3_five"],
    ["train", "itd3_5v5", "trainer.total_frames=0"],
    ["train", "itd3_5v5", "env.kwargs.no_such_field=1"],
    ["train", "rule_based_2v2", "trainer.total_frames=-5"],
])
def test_cli_bad_input_exit_2_and_writes_nothing(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("emfac: error:")
    assert not Path("runs").exists()


def test_cli_recipes_lists_all(capsys):
    assert main(["recipes"]) == 0
    out = capsys.readouterr().out.split()
    for a in ALGOS:
        for n in SCALES:
            assert f"{a}_{n}v{n}" in out


def test_cli_train_and_eval(capsys):
    assert main(["train", "itd3_2v2", *TINY, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    run = Path(summary["run_dir"])
    assert (run / "config.yaml").exists() and (run / "checkpoints" / "last.pt").exists()
    assert main(["eval", str(run), "eval.episodes=6"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["episodes"] == 6 and 0 <= ev["success_rate"] <= 1
    assert json.loads((run / "eval_summary.json").read_text())["episodes"] == 6


def test_a_saved_run_plays_the_game_it_was_trained_on(tmp_path):
    """The saved env.kwargs are the whole game: a field a run left out stays the game's own
    default when the recipes' default for it changed later (the turn rate, here)."""
    from omegaconf import OmegaConf

    from emfac.envs import make_env
    from emfac.recipes import compose, load_run_config

    cfg = compose("itd3_2v2")
    assert cfg.env.kwargs.obs_turn_rate is True  # the recipes' default
    del cfg.env.kwargs["obs_turn_rate"]  # a run saved before that default
    (tmp_path / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
    loaded = load_run_config(tmp_path, ["env.kwargs.max_steps=30"])
    assert "obs_turn_rate" not in loaded.env.kwargs and loaded.env.kwargs.max_steps == 30
    assert make_env(loaded, 1, seed=0).obs_dim == 3 * 2 + 9  # the paper's observation
