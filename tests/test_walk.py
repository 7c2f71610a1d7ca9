"""The walk from the paper's settings to the defaults: its steps, its jobs, its table."""
import itertools

import yaml
from omegaconf import OmegaConf

from emfac.experiments import run_experiment
from emfac.experiments.learning import job
from emfac.experiments.stats import Stats
from emfac.experiments.store_report import levers_block
from emfac.experiments.walk import walk_block, walk_jobs
from emfac.recipes import PAPER_GROUPS, compose, paper_overrides, paper_walk


def test_each_step_gives_one_group_back_from_the_paper_to_the_recipe():
    steps = paper_walk("emfac")
    assert steps[0] == ("paper", paper_overrides("emfac")) and steps[-1][1] == ()
    assert [n for n, _ in steps[1:]] == [*PAPER_GROUPS, "algorithm"]
    for (_, before), (_, after) in itertools.pairwise(steps):
        assert before[len(before) - len(after):] == after  # one group fewer, in order
    # ITD3 has no keys of its own to give back
    assert [n for n, _ in paper_walk("itd3")][-1] == "precision"
    as_paper = OmegaConf.to_container(compose("emfac_5v5", list(steps[0][1])))
    assert as_paper == OmegaConf.to_container(compose("emfac_5v5", ["paper=true"]))


def test_the_walk_ends_on_the_default_job_and_skips_a_step_that_changes_nothing():
    steps = walk_jobs("emfac", 5, [0, 1], "local")
    assert steps[-1][1][0].key == job("emfac", 5, 0, "local").key  # main_results' run
    assert steps[0][1][1].key == job("emfac", 5, 1, "local", extra=("paper=true",)).key
    keys = [js[0].key for _, js in steps]
    assert len(set(keys)) == len(keys)
    # float32 is the default up to 20 per side, so the precision step is its neighbour's job
    assert not any(n.startswith("precision") for n, _ in steps)
    assert any(n.startswith("precision") for n, _ in walk_jobs("emfac", 30, [0], "local"))
    assert steps[1][0] == "networks (algo.share_params, algo.type_input)"


def _row(key, success, seed):
    return {"key": key, "budget": "local", "success_rate": success, "collision_rate": 0.002,
            "seed": seed, "code": "clean"}


def test_the_table_sets_each_step_against_the_one_before():
    steps = walk_jobs("emfac", 5, [0, 1, 2], "local")
    rows = [_row(js[s].key, v, s) for (k, (_, js)), vs in
            zip(enumerate(steps), ([0.30, 0.32, 0.31], [0.60, 0.62, 0.61]))
            for s, v in enumerate(vs)]
    table = walk_block(rows, Stats(200), "local")
    line = next(x for x in table.splitlines() if x.startswith("| 1 |"))
    assert "| 0.610 ± 0.008 |" in line and "| +0.300 |" in line and line.endswith("ahead |")
    # two seeds a step: the difference, but no P and no verdict (stats.MIN_RUNS)
    two = walk_block([r for r in rows if r["seed"] < 2], Stats(200), "local")
    line = next(x for x in two.splitlines() if x.startswith("| 1 |"))
    assert "| +0.300 |" in line and line.endswith("| - | - |")
    assert "not trained" in next(x for x in table.splitlines() if x.startswith("| 2 |"))
    assert "the defaults' networks (algo.share_params, algo.type_input), +0.300" in table
    # a walk step is the walk's, not a lever of the levers table
    groups = {(5, "emfac", "algo.share_params=false"): [_row(steps[0][1][0].key, 0.3, 0)],
              (5, "emfac", "default"): [_row("x", 0.9, 0)]}
    assert levers_block(groups, Stats(200), "local") == "(none)\n"


def test_the_walk_trains_its_steps_at_the_smoke_budget(tmp_path):
    out = run_experiment("walk", ["budget=smoke", "workers=1", f"out={tmp_path}", "algo=itd3",
                                  "scale=2", "seeds=[0]"])
    runs = sorted((tmp_path / "jobs" / "runs").rglob("config.yaml"))
    assert len(runs) == len(walk_jobs("itd3", 2, [0], "smoke"))
    taus = sorted(yaml.safe_load(p.read_text())["trainer"]["tau"] for p in runs)
    assert taus[0] == 0.005 and taus[-1] == compose("itd3_2v2").trainer.tau
    assert "not trained" not in (out / "summary.md").read_text()
