"""The results report: the docs' tables are the store's, stale results are not drawn, a
setting is named from what its configuration changes, the statistics are rliable's."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from emfac.experiments import ExperimentError
from emfac.experiments.job_store import training_config
from emfac.experiments.prose_check import drawn_numbers, reading_text, undrawn_numbers
from emfac.experiments.stats import Stats
from emfac.experiments.store_reading import fill_blocks, read_store, setting_of
from emfac.experiments.store_report import doc_files, make_report

ROOT = Path(__file__).resolve().parents[1]
STORE = ROOT / "results" / "jobs"
LOCAL = ("eval.every_frames=40960", "trainer.total_frames=393216")


@pytest.fixture(scope="module")
def committed_report():
    return make_report(STORE)


def test_the_docs_tables_are_regenerated_from_the_store_byte_for_byte(committed_report):
    blocks, rows, _ = committed_report
    assert rows, "the committed store has fresh results"
    filled = []
    for md in doc_files(ROOT / "docs"):
        text = md.read_text()
        if "<!-- report:" in text:
            filled.append(md.name)
        assert fill_blocks(text, blocks) == text, (
            f"{md.name} differs from the store: run `emfac experiment report "
            f"jobs=results/jobs`")
    assert "results.md" in filled and "README.md" in filled
    results = (ROOT / "docs" / "results.md").read_text()
    for name in ("defaults", "levers", "ablation", "sensitivity", "store"):
        assert f"<!-- report:{name} -->" in results


# the sections of docs/results.md whose numbers come from the command they give, not from
# the job store: the game theory, the analysis of one trained EMFAC, the other environments
NOT_FROM_THE_STORE = ("## Section V's game-theory and analysis experiments",
                      "## Other environments")


def _sections(markdown: str) -> dict[str, str]:
    """``{heading: its text}`` per ``## `` section (the text above the first: ``""``)."""
    parts, heading = {"": []}, ""
    for line in markdown.splitlines():
        if line.startswith("## "):
            heading = line
            parts[heading] = []
        parts[heading].append(line)
    return {h: "\n".join(lines) for h, lines in parts.items()}


def test_every_number_in_a_reading_is_one_the_report_drew(committed_report):
    blocks, rows, _ = committed_report
    drawn = drawn_numbers(blocks, rows)
    readings = {f"docs/results.md {h or '(top)'}": text for h, text in
                _sections((ROOT / "docs" / "results.md").read_text()).items()
                if h not in NOT_FROM_THE_STORE}
    readings["docs/claims.md"] = (ROOT / "docs" / "claims.md").read_text()
    readme = (ROOT / "README.md").read_text()
    end = readme.index("<!-- /report:headline -->")
    # the headline's reading: the README down to the paragraph after the headline block
    readings["README.md (headline)"] = readme[:readme.index("\n\n", readme.index("\n\n", end) + 2)]
    assert "<!-- report:headline -->" in readings["README.md (headline)"]
    undrawn = {name: bad for name, text in readings.items()
               if (bad := undrawn_numbers(reading_text(text), drawn))}
    assert not undrawn, f"numbers the report did not draw: {undrawn}"


def test_the_prose_check_finds_a_number_that_was_not_drawn(committed_report):
    blocks, rows, _ = committed_report
    drawn = drawn_numbers(blocks, rows)
    iqm = blocks["defaults"].split("\n| emfac | ")[1].split(" | ")[1].split()[0]  # EMFAC 5v5
    assert not undrawn_numbers(f"EMFAC ends at {iqm}, about {float(iqm):.2f}.", drawn)
    assert undrawn_numbers(f"EMFAC ends at {iqm}, or 0.1234567.", drawn) == ["0.1234567"]
    # a number in a block, in code or in a table row is not a reading's
    assert reading_text("<!-- report:x -->\n0.123\n<!-- /report:x -->\n`0.456`\n"
                        "| 0.789 |\n").strip() == ""


def _copy(names, store):
    store.mkdir()
    for name in names:
        shutil.copy(STORE / name, store / name)


def test_a_result_edited_by_hand_is_stale_and_not_drawn(tmp_path):
    fresh = sorted(p.name for p in STORE.glob("planner_5v5-s0-c*.json"))
    assert len(fresh) >= 2
    _copy(fresh[:2], tmp_path / "store")
    edited = tmp_path / "store" / fresh[0]
    result = json.loads(edited.read_text())
    result["config"]["eval.episodes"] = 32
    edited.write_text(json.dumps(result))
    kept, stale, _ = read_store(tmp_path / "store")
    assert [r["key"] for r in kept] == [fresh[1][:-5]]
    assert len(stale) == 1 and stale[0].startswith(fresh[0][:-5]) and "eval.episodes" in stale[0]
    blocks, rows, _ = make_report(tmp_path / "store", reps=50)
    assert "1 stale" in blocks["store"] and len(rows) == 1


def _setting(*extra, recipe="itd3_5v5", seed=0):
    overrides = (*LOCAL, f"seed={seed}", *extra)
    return setting_of({"recipe": recipe, "seed": seed, "overrides": list(overrides),
                       "config": training_config(recipe, overrides)})


def test_a_setting_is_named_by_what_it_changes_not_by_how_it_is_spelt():
    assert _setting() == ("local", "default")
    assert _setting("env.kwargs.obs_turn_rate=true") == ("local", "default")  # the default
    assert _setting("algo.mask_done_agents=true")[1] == "mask_done"
    assert _setting("env.kwargs.obs_turn_rate=true", "algo.mask_done_agents=true")[1] \
        == "mask_done"
    assert _setting("env.kwargs.obs_turn_rate=false", "algo.mask_done_agents=true")[1] \
        == "paper_obs+mask_done"
    assert _setting("trainer.total_frames=786432")[1] == "length_x2"
    assert _setting("trainer.updates_per_batch=128", "trainer.total_frames=196608")[1] \
        == "updates_x2+length_x0.5"
    assert _setting("trainer.total_frames=500000")[1] == "trainer.total_frames=500000"
    assert _setting("trainer.gamma=0.95")[1] == "trainer.gamma=0.95"
    assert _setting("algo.planner_memory=false", "env.kwargs.obs_turn_rate=false",
                    recipe="planner_obs_5v5")[1] == "paper_obs+memoryless"


def test_a_sensitivity_point_is_read_from_what_the_setting_changes():
    from emfac.experiments.store_tables import _sweep_point

    dim, rate = "algo.emfac.high_action_dim", "algo.emfac.attention_rate"
    defaults = {dim: 4, rate: 0.3}
    spelt = _setting(f"{dim}=2", f"{rate}=0.3", recipe="emfac_20v20")[1]
    assert _sweep_point(spelt, defaults) == (2.0, 0.3)  # k at the recipe's is left out
    assert _setting(f"{dim}=4", f"{rate}=0.3", recipe="emfac_20v20")[1] == "default"
    assert _sweep_point("default", defaults) == (4.0, 0.3)
    assert _sweep_point(f"{rate}=0.0", defaults) == (4.0, 0.0)
    assert _sweep_point(f"{dim}=8+{rate}=1.0", defaults) == (8.0, 1.0)
    assert _sweep_point("mask_done", defaults) is None  # a lever is not a point
    assert _sweep_point(f"{rate}=0.0+algo.mask_done_agents=true", defaults) is None


def test_the_statistics_are_the_interquartile_mean_and_the_probability_of_improvement():
    stats = Stats(reps=200)
    v = [0.9, 0.1, 0.3, 0.2]
    point, (lo, hi) = stats.iqm("x", v)
    assert point == pytest.approx(np.mean(sorted(v)[1:3]))  # the middle half of four
    assert min(v) <= lo <= point <= hi <= max(v)
    np.random.seed(1)
    first = stats.iqm("x", v)
    np.random.seed(2)  # rliable draws from numpy's global generator: the report seeds it
    assert stats.iqm("x", v) == first
    p, ci = stats.improvement("x>y", [0.8, 0.9, 0.85], [0.1, 0.2, 0.3])
    assert p == 1.0 and ci == (1.0, 1.0)
    # by hand: P(X > Y) over the nine pairs, ties counting half
    x, y = [0.5, 0.7, 0.2], [0.6, 0.1, 0.2]
    by_hand = np.mean([(a > b) + 0.5 * (a == b) for a in x for b in y])
    assert stats.improvement("x>y", x, y)[0] == pytest.approx(by_hand)
    assert stats.improvement("x>y", [0.5], y) is None
    # two a side: four pairs one way would give a one-point interval; no P below three
    assert stats.improvement("x>y", [0.8, 0.9], [0.1, 0.2]) is None


def test_each_distinct_resample_once_gives_rliables_own_estimates():
    import warnings

    from rliable import library, metrics

    from emfac.experiments.stats import _per_distinct_resample

    calls = []

    def iqm(s):
        calls.append(1)
        return np.array([metrics.aggregate_iqm(s)])

    x = np.array([0.91, 0.62, 0.88, 0.62, 0.75])[:, None]  # a tie, and five runs to trim
    y = np.array([0.70, 0.93, 0.64])[:, None]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for fn, scores in ((iqm, x), (metrics.probability_of_improvement, (x, y))):
            np.random.seed(7)
            direct = library.get_interval_estimates(
                {"g": scores}, fn, reps=300, random_state=np.random.RandomState(7))
            np.random.seed(7)
            once = library.get_interval_estimates(
                {"g": scores}, _per_distinct_resample(fn), reps=300,
                random_state=np.random.RandomState(7))
            for a, b in zip(direct, once):
                assert np.ravel(a["g"]) == pytest.approx(np.ravel(b["g"]), rel=1e-12)
            if fn is iqm:
                # 302 evaluations (the point, arch's base, 300 draws), then one per distinct
                # resample: at most C(9, 5) = 126 multisets of five runs
                assert 302 < len(calls) <= 302 + 126


def test_an_unknown_block_is_an_error_and_a_missing_store_is_said():
    with pytest.raises(ExperimentError, match="unknown report block 'nope'"):
        fill_blocks("<!-- report:nope -->\nx\n<!-- /report:nope -->\n", {"store": ""})
    with pytest.raises(ExperimentError, match="no job store"):
        make_report(Path("/nonexistent/store"))
