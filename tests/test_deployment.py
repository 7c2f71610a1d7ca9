"""emfac experiment deployment: exported policies through ONNX Runtime under the faults."""

import csv

import numpy as np
import pytest

from emfac.experiments import make_config, run_experiment
from emfac.experiments.deployment import conditions, play


def test_conditions_are_nominal_each_fault_then_all():
    cfg = make_config("deployment", ["budget=smoke"])
    conds = conditions(cfg)
    names = [c for c, _ in conds]
    assert names[0] == "nominal" and conds[0][1] == {} and names[-1] == "all together"
    singles = conds[1:-1]
    assert len(singles) == 7  # noise, latency 1 and 3, lag, wind + gusts, drops, a loss
    union = {}
    for _, faults in singles:
        union.update({k: v for k, v in faults.items() if k != "obs_latency"})
    everything = conds[-1][1]
    assert {k: v for k, v in everything.items() if k != "obs_latency"} == union
    assert everything["obs_latency"] == 3
    from perimeter_defense import PerimeterDefenseEnv

    for _, faults in conds:  # every condition is a valid environment
        PerimeterDefenseEnv(2, **faults)


class _Pursuit:
    """A stand-in for the exported files: zero action = pure pursuit for the velocity types."""

    def __init__(self):
        self.seen = []

    def act(self, k, obs):
        self.seen.append((k, obs.shape))
        return np.zeros((obs.shape[0], 2), dtype=np.float32)


def test_play_feeds_each_defender_its_own_observation():
    from emfac.recipes import compose

    run_cfg = compose("itd3_2v2")
    policy = _Pursuit()
    m = play(policy, run_cfg, {"dynamics_types": (12,), "wind": False}, episodes=8, seed=0,
             max_steps=250)
    assert {k for k, _ in policy.seen} == {0, 1}
    assert all(shape == (8, 17) for _, shape in policy.seen)  # (games, own obs_dim)
    # pure pursuit by the fast-enough velocity type intercepts some attackers
    assert 0 < m["success_rate"] <= 1
    lost = play(_Pursuit(), run_cfg, {"dynamics_types": (12,), "wind": False,
                                      "defender_loss_step": 0}, episodes=8, seed=0)
    assert lost["success_rate"] <= 0.5 + 1e-9 <= m["success_rate"] + 0.5


@pytest.mark.filterwarnings("ignore")
def test_smoke_budget_writes_table_and_png(tmp_path):
    out = run_experiment("deployment", ["budget=smoke", f"out={tmp_path}", "workers=1",
                                        "episodes=3"])
    png = out / "deployment.png"
    assert png.exists() and png.stat().st_size > 10_000
    rows = list(csv.DictReader((out / "deployment.csv").read_text().splitlines()))
    assert len(rows) == 2 * 9 * 2  # (emfac, the scripted yardstick) x conditions x scales
    assert {r["scale"] for r in rows} == {"2v2", "5v5"}
    assert {r["policy"] for r in rows} == {"emfac", "rule_based"}
    for r in rows:
        assert 0 <= float(r["success_%"]) <= 100
    lost = [r for r in rows if r["condition"].startswith("defender lost")]
    assert all(float(r["success_%"]) <= 100 * (1 - 1 / int(r["scale"][0])) + 1e-6 for r in lost)
    runs = list(csv.DictReader((out / "deployment_runs.csv").read_text().splitlines()))
    assert all(float(r["parity_max_abs_diff"]) <= 1e-5 for r in runs if r["policy"] == "emfac")
    summary = (out / "summary.md").read_text()
    assert "98.78" in summary and "| nominal | 2v2 |" in summary
    assert (out / "policies").is_dir()
    folder = next((out / "policies").iterdir())
    assert {p.name for p in folder.iterdir()} == {"defender_0.onnx", "defender_1.onnx",
                                                  "policy.json"} or (folder / "policy.json").exists()
