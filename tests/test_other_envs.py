"""The trainer on other TorchRL environments (``env.name``): recipes ``<algo>_<env>``."""
import json
from pathlib import Path

import pytest
import torch
from test_trainer_common import game  # noqa: F401

from emfac.cli import main
from emfac.envs import ENVS, env_info, make_env
from emfac.evaluate import evaluate
from emfac.recipes import RecipeError, compose, list_recipes
from emfac.trainer import start_run

G = "defenders"
RECIPES = ["itd3_pendulum", "iddpg_simple_spread", "maddpg_simple_spread", "itd3_navigation",
           "maddpg_navigation"]
# tiny budgets: a few batches, small nets, four evaluation episodes
TINY = [
    "trainer.total_frames=128", "trainer.frames_per_batch=32", "env.num_envs=4",
    "trainer.updates_per_batch=2", "trainer.init_random_frames=32",
    "trainer.learning_starts=32", "trainer.batch_size=16", "algo.hidden=[16,16]",
    "eval.episodes=4", "eval.num_envs=4", "trainer.progress=false",
    "logger.every_frames=32", "eval.every_frames=64", "checkpoint.every_frames=64",
    "trainer.buffer_size=1000", "trainer.num_threads=1",
]


@pytest.mark.parametrize("recipe", RECIPES)
def test_env_recipe_trains_and_evaluates(recipe, capsys):
    assert recipe in list_recipes()
    assert main(["train", recipe, *TINY, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    run = Path(summary["run_dir"])
    on_disk = json.loads((run / "summary.json").read_text())
    assert on_disk["frames"] == 128 and on_disk["updates"] > 0
    assert on_disk["episodes"] == 4 and isinstance(on_disk["test_reward"], float)
    # outcomes the environment does not have are absent, not invented
    assert "success_rate" not in on_disk and "collision_rate" not in on_disk
    header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    assert "eval_test_reward" in header and "train_success_rate" in header
    assert main(["eval", str(run)]) == 0
    again = json.loads((run / "eval_summary.json").read_text())
    assert again["test_reward"] == pytest.approx(on_disk["test_reward"])  # same episodes
    # the game-only commands say so instead of failing inside the game's code
    assert main(["export", str(run), "--format", "torchscript"]) == 2
    assert "perimeter-defense game" in capsys.readouterr().err


def test_env_group_keys_scaled_actions_and_truncation():
    """Pendulum as a one-agent group: actions in [-1, 1] reach the env in [-2, 2]; the
    200-step time limit is done but not terminated (it bootstraps)."""
    cfg = compose("itd3_pendulum")
    env = make_env(cfg, 2, seed=0)
    info = env_info(env)
    assert (info["n_agents"], info["obs_dim"], info["state_dim"], info["action_dim"]) == (
        1, 3, 3, 1)
    spec = info["action_spec"]
    assert spec.space.low.min() == -1 and spec.space.high.max() == 1
    td = env.reset()
    td.set((G, "action"), torch.ones(2, 1, 1))
    assert torch.equal(env.transform.inv(td.clone())["action"], torch.full((2, 1), 2.0))
    roll = env.rollout(200, break_when_any_done=False)
    nxt = roll["next"]
    assert nxt["done"][:, -1].all() and not nxt["terminated"].any()
    assert nxt[G, "done"][:, -1].all() and not nxt[G, "terminated"].any()
    ret = nxt[G, "reward"].sum(1).reshape(2)
    assert torch.allclose(nxt["episode_reward"][:, -1].reshape(2), ret, rtol=1e-4)


def test_simple_spread_actions_scaled_to_its_bounds():
    env = make_env(compose("maddpg_simple_spread"), 1, seed=0)
    base = env.base_env.full_action_spec_unbatched[(G, "action")].space
    assert base.low.min() == 0 and base.high.max() == 1
    td = env.reset()
    td.set((G, "action"), -torch.ones(1, 3, 5))
    assert torch.equal(env.transform.inv(td.clone())[G, "action"], torch.zeros(1, 3, 5))
    assert env_info(env)["state_dim"] == 54  # the env's own state(): 3 agents x 18


def test_itd3_pendulum_beats_the_random_policy():
    """A short run (1 500 steps, smaller nets, 3 updates per step, faster targets and
    learning rates) already swings the pendulum up; the random policy, on the same
    evaluation episodes, does not (about -1 100). Measured here: about -260 against -1 130."""
    from torchrl.envs.utils import RandomPolicy

    small = ["trainer.total_frames=1500", "trainer.frames_per_batch=10",
             "trainer.updates_per_batch=30", "trainer.init_random_frames=300",
             "trainer.learning_starts=300", "trainer.batch_size=64", "algo.hidden=[64,64]",
             "trainer.tau=0.02", "trainer.actor_lr=0.002", "trainer.critic_lr=0.002",
             "eval.episodes=8", "eval.num_envs=8", "eval.every_frames=100000",
             "checkpoint.every_frames=100000", "trainer.progress=false",
             "trainer.num_threads=1"]
    cfg = compose("itd3_pendulum", small)
    env = make_env(cfg, int(cfg.eval.episodes), int(cfg.eval.seed))
    torch.manual_seed(0)
    rnd = evaluate(RandomPolicy(env.full_action_spec), cfg, env=env)
    trained = start_run(cfg).train()
    assert trained["episodes"] == rnd["episodes"] == 8
    assert rnd["test_reward"] < -1000
    assert trained["test_reward"] > rnd["test_reward"] + 300, (trained, rnd)


def test_bad_env_name_lists_the_known_ones(capsys):
    with pytest.raises(RecipeError, match="unknown env.name 'atari'; known: " +
                       ", ".join(ENVS)):
        compose("itd3_pendulum", ["env.name=atari"])
    assert main(["train", "itd3_5v5", "env.name=atari"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "perimeter_defense, gym, mpe, vmas" in err
    assert not Path("runs").exists()


def test_bad_task_is_a_clear_error():
    with pytest.raises(RecipeError, match="cannot build gym task 'NoSuchEnv-v0'"):
        make_env(compose("itd3_pendulum", ["env.task=NoSuchEnv-v0"]), 1, seed=0)


def test_env_file_replaces_the_games_kwargs():
    assert dict(compose("itd3_pendulum").env.kwargs) == {}
    assert dict(compose("maddpg_simple_spread").env.kwargs) == {"max_cycles": 25,
                                                               "local_ratio": 0.5}
    assert compose("itd3_5v5").env.kwargs.action_repeat == 4
    assert compose("itd3_5v5").env.name == "perimeter_defense"


def test_unknown_environment_file_names_the_known_ones():
    with pytest.raises(RecipeError, match="pendulum"):
        compose("itd3_cartpole")


def test_rule_based_needs_the_game():
    with pytest.raises(RecipeError, match="has no rule-based policy"):
        start_run(compose("itd3_pendulum", ["algo.actor=rule_based", "algo.learn=false"]))
