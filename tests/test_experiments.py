"""Every Section V experiment at the smoke budget writes its figure, its numbers and a summary."""

import csv
import json

import pytest
import torch

from emfac.experiments import ExperimentError, make_config, run_experiment
from emfac.run_files import BufferChunks


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


def _outputs(out):
    names = {p.suffix for p in out.iterdir() if p.is_file()}
    assert {".png", ".csv", ".md"} <= names, sorted(p.name for p in out.iterdir())
    assert (out / "summary.md").read_text().startswith("# ")


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_nash_verification_satisfies_the_theorem(tmp_path):
    out = run_experiment("nash_verification", ["budget=smoke", f"out={tmp_path}"])
    _outputs(out)
    rows = _rows(out / "nash_verification.csv")
    by = {}
    for r in rows:
        by.setdefault(r["setting"], []).append(float(r["payoff"]))
    assert max(abs(p) for p in by["both Nash"]) < 1e-6  # both Nash: they tie at B*
    assert min(by["only attacker Nash"]) > 0  # the deviating defender loses time
    assert max(by["only defender Nash"]) < 0  # the deviating attacker loses time


def test_winning_region(tmp_path):
    out = run_experiment("winning_region", ["budget=smoke", f"out={tmp_path}"])
    _outputs(out)
    assert len(_rows(out / "zero_payoff_surface.csv")) > 100


@pytest.mark.parametrize("name, extra", [
    ("main_results", ["algos=[rule_based,itd3,emfac]"]),
    ("rates", ["algos=[matd3,hatd3]"]),
    ("runtime", ["algos=[mtmfac]"]),
    ("ablation", ["algos=[emfac,emfac_wo_att_s]"]),
    ("sensitivity", []),
    ("high_level_actions", []),
    ("attention", []),
    ("trajectories", []),
])
def test_learning_experiments_at_smoke_budget(tmp_path, name, extra):
    out = run_experiment(name, ["budget=smoke", "workers=1", f"out={tmp_path}", *extra])
    _outputs(out)


def test_an_interrupted_experiment_resumes_its_finished_runs(tmp_path):
    args = ["budget=smoke", "workers=1", f"out={tmp_path}", "algos=[itd3]"]
    run_experiment("main_results", args)
    job = next((tmp_path / "jobs").glob("*.json"))
    first = json.loads(job.read_text())
    stamp = job.stat().st_mtime_ns
    run_experiment("main_results", args)
    assert job.stat().st_mtime_ns == stamp  # not run again
    assert len(list((tmp_path / "jobs" / "runs").rglob("summary.json"))) == 1
    assert json.loads(job.read_text())["run_dir"] == first["run_dir"]


def test_a_stopped_job_goes_on_from_its_checkpoint_and_buffer(tmp_path, monkeypatch, capsys):
    from emfac import trainer as trainer_module
    from emfac.experiments.learning import job
    from emfac.experiments.runner import run_job, stopped_at
    from emfac.signals import Interrupted

    j = job("itd3", 2, 0, "smoke", extra=("trainer.total_frames=320",))
    runs = tmp_path / "runs"
    assert stopped_at(j, tmp_path) is None  # no run yet
    start = trainer_module.start_run

    def start_then_stop(cfg):  # as a signal would: the update loop sees stop_requested
        t = start(cfg)
        update = t.update

        def update_then_stop(td):
            if t.frames >= 128:
                t.stop_requested = True
            return update(td)

        t.update = update_then_stop
        return t

    monkeypatch.setattr(trainer_module, "start_run", start_then_stop)
    with pytest.raises(Interrupted):
        run_job(j, str(runs), in_process=True)
    monkeypatch.undo()
    ckpt = runs / j.recipe / j.key / "checkpoints"
    stop = torch.load(ckpt / "last.pt", weights_only=True)["frames"]
    assert 128 <= stop < 320
    assert BufferChunks(ckpt).files()[-1][0] == stop  # the replay's chunk of that checkpoint
    assert stopped_at(j, tmp_path).startswith(f"{stop} of 320 frames in its checkpoint")
    capsys.readouterr()
    result = run_job(j, str(runs), in_process=True)
    assert "refills" not in capsys.readouterr().err  # the stopped run's buffer was read back
    assert result["frames"] == 320 and result["resumed_at_frames"] == [stop]
    assert [r["frames"] for r in result["curve"]] == [64 * k for k in range(1, 6)]
    assert not BufferChunks(ckpt).files()  # a finished job's buffer is not kept


def test_a_job_killed_outright_goes_on_with_the_replay_of_its_last_checkpoint(
        tmp_path, monkeypatch, capsys):
    """No signal reaches it (a machine that goes away): the chunks of the checkpoint it
    reached rebuild its replay, so it refills nothing and makes the updates of a run that
    was not stopped."""
    from emfac import trainer as trainer_module
    from emfac.experiments.learning import job
    from emfac.experiments.runner import run_job

    class Killed(Exception):
        pass

    j = job("itd3", 2, 0, "smoke", extra=("trainer.total_frames=320",))
    runs = tmp_path / "runs"
    start = trainer_module.start_run

    def start_then_die(cfg):
        t = start(cfg)
        t.hooks["checkpoint"].append(lambda tr: (_ for _ in ()).throw(Killed())
                                     if tr.frames >= 128 else None)
        return t

    monkeypatch.setattr(trainer_module, "start_run", start_then_die)
    with pytest.raises(Killed):
        run_job(j, str(runs), in_process=True)
    monkeypatch.undo()
    capsys.readouterr()
    result = run_job(j, str(runs), in_process=True)
    assert "refills" not in capsys.readouterr().err
    unbroken = run_job(j, str(tmp_path / "unbroken"), in_process=True)
    assert result["resumed_at_frames"] and result["updates"] == unbroken["updates"]


def test_experiments_sharing_a_job_store_train_a_run_once(tmp_path):
    store = tmp_path / "store"
    common = ["budget=smoke", "workers=1", f"jobs={store}", "algos=[itd3]"]
    run_experiment("main_results", [*common, f"out={tmp_path / 'main'}"])
    run_experiment("runtime", [*common, f"out={tmp_path / 'runtime'}"])
    assert len(list((store / "runs").rglob("summary.json"))) == 1
    assert len(_rows(tmp_path / "runtime" / "runtime.csv")) == 1


def test_a_part_of_a_grid_trains_the_whole_grid_s_jobs(tmp_path):
    common = ["budget=smoke", "workers=1", f"jobs={tmp_path / 'store'}", "algos=[itd3]"]
    run_experiment("main_results", [*common, "seeds=[1]", f"out={tmp_path / 'part'}"])
    (part,) = (tmp_path / "store").glob("*.json")
    stamp = part.stat().st_mtime_ns
    run_experiment("main_results", [*common, "seeds=[0,1]", f"out={tmp_path / 'whole'}"])
    assert part.stat().st_mtime_ns == stamp  # the part's run is the whole grid's seed 1
    assert len(list((tmp_path / "store").glob("*.json"))) == 2
    assert {r["seed"] for r in _rows(tmp_path / "whole" / "curves.csv")} == {"0", "1"}
    out = run_experiment("main_results", [*common, "scales=[1]", f"out={tmp_path / 'one'}"])
    assert {r["scale"] for r in _rows(out / "curves.csv")} == {"1"}


def test_train_false_reports_the_stored_part_and_lists_the_rest(tmp_path, capsys):
    common = ["budget=smoke", "workers=1", f"jobs={tmp_path / 'store'}", "algos=[itd3]"]
    run_experiment("main_results", [*common, "seeds=[1]", f"out={tmp_path / 'part'}"])
    capsys.readouterr()
    out = run_experiment("main_results", [*common, "seeds=[0,1]", "train=false",
                                          f"out={tmp_path / 'look'}"])
    said = capsys.readouterr().out
    assert "not trained yet: itd3_2v2-s0-" in said and "itd3_2v2-s1-" not in said
    assert len(list((tmp_path / "store").glob("*.json"))) == 1  # seed 0 was not trained
    assert {r["seed"] for r in _rows(out / "curves.csv")} == {"1"}
    summary = (out / "summary.md").read_text()
    assert "Not trained yet (1 run;" in summary and "itd3_2v2-s0-" in summary
    assert "itd3_2v2-s1-" not in summary.split("Not trained yet")[1]
    with pytest.raises(ExperimentError, match="holds none"):
        run_experiment("deployment", ["budget=smoke", f"jobs={tmp_path / 'empty'}",
                                      "train=false", f"out={tmp_path / 'dep'}"])


def test_ray_launcher_runs_a_smoke_experiment(tmp_path):
    pytest.importorskip("ray")
    out = run_experiment("main_results", ["budget=smoke", "launcher=ray", f"out={tmp_path}",
                                           "algos=[itd3]"])
    _outputs(out)
    assert len(list((out / "jobs").glob("*.json"))) == 1


@pytest.mark.parametrize("name, overrides, match", [
    ("no_such_experiment", [], "unknown experiment"),
    ("nash_verification", ["typo=1"], "no key 'typo'"),
    ("nash_verification", ["budget=huge"], "budget"),
    ("nash_verification", ["samples"], "key=value"),
])
def test_bad_experiment_input(name, overrides, match):
    with pytest.raises(ExperimentError, match=match):
        make_config(name, overrides)


def test_type_share_against_hand_cases():
    from emfac.experiments.analysis import type_share

    types = torch.tensor([0, 0, 1, 1])
    same_means = torch.tensor([[1.0, 0], [-1, 0], [1, 0], [-1, 0]])
    assert type_share(same_means, types) == 0.0
    points = torch.tensor([[2.0, 1], [2, 1], [-2, 0], [-2, 0]])
    assert abs(type_share(points, types) - 1.0) < 1e-6
    # half and half: means +-1 per type, spread +-1 within: between 4, total 8
    half = torch.tensor([[2.0], [0], [0], [-2]])
    assert abs(type_share(half, types) - 0.5) < 1e-6
    assert type_share(half * 37.0, types) == pytest.approx(0.5)  # scale-free


def test_the_ablation_trains_a_part_on_main_results_jobs(tmp_path):
    """``seeds`` picks a part of the ablation; its jobs are main_results' at the big scale, so
    a run trained by one experiment is not trained again by the other."""
    store = tmp_path / "store"
    common = ["budget=smoke", "workers=1", f"jobs={store}", "algos=[mtmfac]"]
    run_experiment("ablation", [*common, "seeds=[1]", f"out={tmp_path / 'ablation'}"])
    assert [p.name.split("-")[1] for p in store.glob("*.json")] == ["s1"]
    run_experiment("main_results", [*common, "scales=[3]", "seeds=[1]",
                                    f"out={tmp_path / 'main'}"])
    assert len(list((store / "runs").rglob("summary.json"))) == 1


def test_the_sweeps_take_a_scale_and_a_part_of_their_seeds(tmp_path):
    """``scale`` moves the ablation and the sensitivity sweep off the budget's big scale (the
    paper's is 20) onto main_results' jobs of that scale; ``seeds`` trains a part of the sweep."""
    store = tmp_path / "store"
    common = ["budget=smoke", "workers=1", f"jobs={store}", "scale=2", "seeds=[1]"]
    out = run_experiment("sensitivity", [*common, "dims=[4]", "rates=[0.3]",
                                         f"out={tmp_path / 'sens'}"])
    assert [p.name.split("-")[:2] for p in store.glob("*.json")] == [["emfac_2v2", "s1"]]
    assert (out / "summary.md").read_text().startswith("# Sensitivity at 2v2")
    run_experiment("ablation", [*common, "algos=[mtmfac]", f"out={tmp_path / 'abl'}"])
    run_experiment("main_results", ["budget=smoke", "workers=1", f"jobs={store}",
                                    "algos=[mtmfac]", "seeds=[1]", f"out={tmp_path / 'main'}"])
    assert len(list((store / "runs").rglob("summary.json"))) == 2  # main_results reused it


def test_the_sweeps_default_point_is_main_results_emfac_run(tmp_path):
    """Dimension 4 at k 0.3 is EMFAC's recipe as it stands: the sweep takes main_results'
    run for it instead of training the same configuration again under another key, and a
    setting that changes the recipe is still a job of its own."""
    store = tmp_path / "store"
    common = ["budget=smoke", "workers=1", f"jobs={store}", "seeds=[0]"]
    run_experiment("main_results", [*common, "algos=[emfac]", "scales=[2]",
                                    f"out={tmp_path / 'main'}"])
    [stored] = [p.name for p in store.glob("*.json")]
    out = run_experiment("sensitivity", [*common, "scale=2", "dims=[4,2]", "rates=[0.3]",
                                         "train=false", f"out={tmp_path / 'sens'}"])
    assert [p.name for p in store.glob("*.json")] == [stored]
    summary = (out / "summary.md").read_text()
    assert "| 4 | 1 |" in summary
    after_the_table = summary.split("| 4 | 1 |")[-1]
    assert "emfac_2v2-s0-" in after_the_table  # dimension 2: listed as missing
    assert stored.removesuffix(".json") not in after_the_table


def _train_by_hand(tmp_path, extra=()):
    """What ``emfac train itd3_2v2 <the smoke job's overrides> trainer.num_threads=1`` makes."""
    from emfac.experiments.learning import job
    from emfac.recipes import compose
    from emfac.trainer import start_run

    j = job("itd3", 2, 0, "smoke")
    cfg = compose(j.recipe, [*j.overrides, "trainer.num_threads=1", "trainer.progress=false",
                             f"run.root={tmp_path / 'by_hand'}", *extra])
    return j, start_run(cfg).train()


def test_a_run_trained_by_hand_enters_the_store_as_its_job(tmp_path):
    j, summary = _train_by_hand(tmp_path)
    store = tmp_path / "store"
    common = ["budget=smoke", "workers=1", f"jobs={store}", "algos=[itd3]", f"out={tmp_path}"]
    run_experiment("main_results", [*common, f"add_runs=[{summary['run_dir']}]"])
    stored = json.loads((store / f"{j.key}.json").read_text())
    assert stored["success_rate"] == summary["success_rate"]
    from pathlib import Path
    assert not Path(stored["run_dir"]).is_absolute()  # relative to the store
    assert (store / stored["run_dir"]).resolve() == Path(summary["run_dir"]).resolve()
    assert len(stored["curve"]) >= 1
    assert not (store / "runs").exists()  # nothing was trained again


def test_a_run_of_one_half_of_the_sensitivity_sweep_enters_the_store(tmp_path):
    """A run of the dimension sweep is not refused by the attention-rate sweep, whose jobs it
    matches none of: the two halves are one experiment."""
    from emfac.experiments.learning import job
    from emfac.recipes import compose
    from emfac.trainer import start_run

    ov = ("algo.emfac.high_action_dim=2", "algo.emfac.attention_rate=0.3")
    j = job("emfac", 2, 0, "smoke", extra=ov)
    cfg = compose(j.recipe, [*j.overrides, "trainer.num_threads=1", "trainer.progress=false",
                             f"run.root={tmp_path / 'by_hand'}"])
    summary = start_run(cfg).train()
    store = tmp_path / "store"
    out = run_experiment("sensitivity", [
        "budget=smoke", "workers=1", f"jobs={store}", "scale=2", "seeds=[0]", "dims=[2]",
        "rates=[0.3]", "train=false", f"out={tmp_path / 'sens'}",
        f"add_runs=[{summary['run_dir']}]"])
    assert [p.name for p in store.glob("*.json")] == [f"{j.key}.json"]
    assert "| 2 | 1 |" in (out / "summary.md").read_text()


@pytest.mark.parametrize("extra, said", [(["trainer.tau=0.2"], "trainer.tau"),
                                         (["trainer.num_threads=2"], "num_threads=2")])
def test_a_run_that_is_not_the_job_is_refused_with_the_reason(tmp_path, extra, said):
    _, summary = _train_by_hand(tmp_path, extra)
    torch.set_num_threads(1)
    with pytest.raises(ExperimentError, match=said):
        run_experiment("main_results", ["budget=smoke", "workers=1", "algos=[itd3]",
                                        f"out={tmp_path}", f"add_runs=[{summary['run_dir']}]"])
    assert not list((tmp_path / "jobs").glob("*.json"))


def test_levers_reuse_main_results_base_job_and_train_each_lever(tmp_path):
    """The ``base`` lever is main_results' job; each lever (and ``+`` of two) is one job per
    seed whose run has the lever's overrides; the summary splits success by control variant."""
    store = tmp_path / "store"
    common = ["budget=smoke", "workers=1", f"jobs={store}", "seeds=[0]", "algos=[itd3]"]
    run_experiment("main_results", [*common, "scales=[2]", f"out={tmp_path / 'main'}"])
    out = run_experiment("levers", [*common, "scale=2",
                                    "levers=[base,turn_rate,paper_obs,paper_obs+mask_done]",
                                    f"out={tmp_path / 'levers'}"])
    runs = sorted(p for p in (store / "runs").rglob("config.yaml") if "itd3" in str(p))
    # base came from main_results, and turn_rate spells out the default: it is base's job
    assert len(runs) == 3
    rows = {r["setting"]: r for r in _rows(out / "levers.csv")}
    assert {"paper_obs", "paper_obs+mask_done", "reference"} <= set(rows)
    refs = [r["algo"] for r in _rows(out / "levers.csv") if r["setting"] == "reference"]
    assert sorted(refs) == ["planner", "rule_based"]  # the top line and the baseline
    assert "success_acceleration_mean" in rows["paper_obs"]
    import yaml
    cfgs = [yaml.safe_load(p.read_text()) for p in runs]
    assert sorted((c["env"]["kwargs"]["obs_turn_rate"], c["algo"]["mask_done_agents"])
                  for c in cfgs) == [(False, False), (False, True), (True, False)]
    with pytest.raises(ExperimentError, match="unknown lever"):
        run_experiment("levers", [*common, "scale=2", "levers=[bogus]",
                                  f"out={tmp_path / 'bad'}"])


def test_observation_split_puts_the_planners_above_the_rule_based_defence(tmp_path):
    out = run_experiment("observation_split", ["budget=smoke", "workers=1", "scales=[3]",
                                               f"jobs={tmp_path / 'store'}", f"out={tmp_path}"])
    rows = _rows(out / "observation_split.csv")
    by = {(r["policy"], r["observation"]): float(r["success_rate"]) for r in rows}
    assert len(by) == 8
    assert by[("planner (privileged)", "paper")] >= by[("rule_based", "paper")]


def test_the_store_knows_what_each_result_is(tmp_path):
    """A result records its resolved configuration, code and library versions; two spellings
    of one configuration are one job; a result edited by hand is stale (never drawn, listed
    with the differing key, trained again); a result stored without its configuration is
    legacy, drawn only with legacy=true and labelled."""
    from emfac.experiments.job_store import lookup, make_job
    from emfac.experiments.learning import job

    store = tmp_path / "store"
    common = ["budget=smoke", "workers=1", f"jobs={store}", "algos=[itd3]", "scales=[2]",
              "seeds=[0]"]
    run_experiment("main_results", [*common, f"out={tmp_path / 'a'}"])
    j = job("itd3", 2, 0, "smoke")
    path = store / f"{j.key}.json"
    stored = json.loads(path.read_text())
    assert stored["config"]["algo.name"] == "itd3" and stored["config"]["seed"] == 0
    assert {"commit", "dirty", "torch", "torchrl", "tensordict", "cpu", "threads"} <= set(
        stored["provenance"])
    # another spelling of the same configuration (the default tau written out) is the job
    same = make_job(j.recipe, 0, (*j.overrides, "trainer.tau=0.05"))
    assert same.key == j.key and lookup(same, store)[0] == "fresh"
    # edited by hand: stale, not drawn, named
    stored["config"]["trainer.gamma"] = 0.5
    path.write_text(json.dumps(stored))
    out = run_experiment("main_results", [*common, "train=false", f"out={tmp_path / 'b'}"])
    summary = (out / "summary.md").read_text()
    assert "stale" in summary and "trainer.gamma" in summary
    assert _rows(out / "final.csv") == []
    # legacy: the same result without its configuration, under the old key
    del stored["config"]
    path.unlink()
    (store / f"{j.legacy_key}.json").write_text(json.dumps({**stored, "run_dir": "gone"}))
    assert lookup(j, store)[0] == "legacy"
    out = run_experiment("main_results", [*common, "train=false", f"out={tmp_path / 'c'}"])
    assert _rows(out / "final.csv") == []
    out = run_experiment("main_results", [*common, "train=false", "legacy=true",
                                          f"out={tmp_path / 'd'}"])
    [row] = _rows(out / "final.csv")
    assert row["setting"] == "(legacy)"


def test_a_legacy_result_whose_run_folder_shows_its_configuration_is_adopted(tmp_path):
    from emfac.experiments.job_store import lookup
    from emfac.experiments.learning import job

    store = tmp_path / "store"
    run_experiment("main_results", ["budget=smoke", "workers=1", f"jobs={store}",
                                    "algos=[itd3]", "scales=[2]", "seeds=[0]", f"out={tmp_path}"])
    j = job("itd3", 2, 0, "smoke")
    stored = json.loads((store / f"{j.key}.json").read_text())
    for k in ("config", "provenance", "overrides"):
        del stored[k]
    (store / f"{j.key}.json").unlink()
    (store / "itd3_2v2-s0-0123abcd.json").write_text(json.dumps(stored))  # any spelling
    status, result, _ = lookup(j, store)
    assert status == "fresh" and result["config"]["algo.name"] == "itd3"
    assert "adopted" in result["provenance"]
    assert (store / f"{j.key}.json").exists() and not (store / "itd3_2v2-s0-0123abcd.json").exists()
    # a run folder of another configuration is not adopted
    other = job("itd3", 2, 0, "smoke", extra=("trainer.gamma=0.9",))
    assert lookup(other, store)[0] == "missing"


def test_an_added_key_at_its_original_value_renames_and_stales_nothing(monkeypatch):
    """job_store.ADDED_KEYS: an option added after results were stored leaves their jobs as
    they were at its original value, and is another job at any other."""
    from emfac.experiments import job_store

    stored = job_store.training_config("itd3_5v5", ("seed=0",))
    stored.pop("algo.action_penalty")  # a result stored before the key existed
    monkeypatch.setattr(job_store, "ADDED_KEYS",
                        {**job_store.ADDED_KEYS, "algo.action_penalty": 0.0})
    job_store._training_config.cache_clear()
    try:
        want = job_store.training_config("itd3_5v5", ("seed=0",))
        assert not job_store._differences(want, stored)  # fresh, and under its old key:
        assert job_store.make_job("itd3_5v5", 0, ("seed=0",)).key.endswith(
            job_store.config_digest(stored))
        other = job_store.training_config("itd3_5v5", ("seed=0", "algo.action_penalty=0.1"))
        assert job_store._differences(other, stored) == {
            "algo.action_penalty": (0.1, "<absent>")}
    finally:
        job_store._training_config.cache_clear()


def test_a_result_keyed_with_a_key_that_no_longer_counts_is_the_jobs(tmp_path):
    """algo.vmap_critics orders the same arithmetic (a _PLACE_KEYS entry): a result stored
    while its configuration and key held it, at either value, is the job's fresh result and
    moves to the job's key; one whose configuration differs in a key that counts stays
    stale."""
    from emfac.experiments import job_store
    from emfac.experiments.learning import job

    store = tmp_path / "store"
    run_experiment("main_results", ["budget=smoke", "workers=1", f"jobs={store}",
                                    "algos=[itd3]", "scales=[2]", "seeds=[0]", f"out={tmp_path}"])
    j = job("itd3", 2, 0, "smoke")
    path = store / f"{j.key}.json"
    stored = json.loads(path.read_text())
    assert "algo.vmap_critics" not in stored["config"]
    for value in (True, False):
        old = {**stored["config"], "algo.vmap_critics": value}
        old_key = f"{j.key.rsplit('-c', 1)[0]}-c{job_store.config_digest(old)}"
        assert old_key != j.key
        for f in store.glob("*.json"):
            f.unlink()
        (store / f"{old_key}.json").write_text(json.dumps({**stored, "key": old_key,
                                                           "config": old}))
        status, result, _ = job_store.lookup(j, store)
        assert status == "fresh" and result["key"] == j.key and result["config"] == old
        assert [f.stem for f in store.glob("*.json")] == [j.key]  # moved to the job's key
    path.unlink()
    old["trainer.gamma"] = 0.5
    (store / f"{old_key}.json").write_text(json.dumps({**stored, "config": old}))
    status, _, why = job_store.lookup(j, store)
    assert status == "stale" and "trainer.gamma" in why and "vmap" not in why


def test_every_lever_composes_and_sets_what_it_says():
    """Each entry of levers.LEVERS is a valid change of a recipe: it composes, passes the
    recipe's validation and the game's, and leaves each key at the value it names."""
    import yaml
    from omegaconf import OmegaConf
    from perimeter_defense import GameConfig

    from emfac.experiments.levers import LEVERS
    from emfac.recipes import compose, validate

    for name, overrides in LEVERS.items():
        cfg = compose("itd3_5v5", list(overrides))
        validate(cfg)
        GameConfig(**OmegaConf.to_container(cfg.env.kwargs, resolve=True)).validate(5, 5)
        for o in overrides:
            key, value = o.split("=", 1)
            got = OmegaConf.select(cfg, key)
            got = OmegaConf.to_container(got) if OmegaConf.is_config(got) else got
            assert got == yaml.safe_load(value), (name, key)
