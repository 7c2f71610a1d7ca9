import csv
import json
import os
import sys
import traceback
from pathlib import Path

import pytest
import torch
from test_trainer_common import TINY, game  # noqa: F401

from emfac.envs import env_info
from emfac.recipes import compose
from emfac.registry import CRITIC_INPUTS
from emfac.trainer import Interrupted, Trainer, resume_run, start_run

ALGOS = ["rule_based", "iddpg", "itd3", "maddpg", "matd3"]


def rows(run: Path):
    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("n", [2, 5])
@pytest.mark.parametrize("algo", ALGOS)
def test_recipe_end_to_end(algo, n):
    trainer = start_run(compose(f"{algo}_{n}v{n}", TINY))
    summary = trainer.train()
    run = trainer.run_dir
    on_disk = json.loads((run / "summary.json").read_text())
    assert on_disk == json.loads(json.dumps(summary))
    for k in ("success_rate", "collision_rate", "test_reward", "frames", "wall_time_s"):
        assert k in on_disk
    assert 0 <= on_disk["success_rate"] <= 1 and 0 <= on_disk["collision_rate"] <= 1
    assert (run / "config.yaml").exists() and (run / "checkpoints" / "last.pt").exists()
    if algo == "rule_based":
        assert on_disk["frames"] == 0
    else:
        assert on_disk["frames"] == 128 and on_disk["updates"] > 0
        frames = [int(r["frames"]) for r in rows(run)]
        assert frames == [32, 64, 96, 128]


class Killed(Exception):
    pass


def test_resume_continues_frames_and_metrics_exactly():
    ref = start_run(compose("matd3_2v2", TINY + ["run.id=ref"]))
    ref.train()
    ref_frames = [r["frames"] for r in rows(ref.run_dir)]

    trainer = start_run(compose("matd3_2v2", TINY + ["run.id=killed"]))

    def kill(t):
        if t.frames == 64:
            raise Killed

    trainer.hooks["checkpoint"].append(kill)
    with pytest.raises(Killed):
        trainer.train()
    run = trainer.run_dir
    assert not (run / "summary.json").exists()
    # simulate rows written after the checkpoint, before the kill: they must be dropped
    with open(run / "metrics.csv", "a") as f:
        f.write("96,0,0,0,0,0,,,,,,,,\n")
    resumed = resume_run(run)
    assert resumed.frames == 0  # not loaded until train()
    summary = resumed.train(resume=True)
    assert summary["frames"] == 128
    got = rows(run)
    assert [r["frames"] for r in got] == ref_frames
    assert len({r["frames"] for r in got}) == len(got)
    updates = [int(r["updates"]) for r in got]
    assert updates == sorted(updates)
    assert [int(r["updates"]) for r in rows(ref.run_dir)] == updates


def test_resume_via_cli(capsys):
    from emfac.cli import main

    trainer = start_run(compose("itd3_2v2", TINY + ["run.id=k"]))
    trainer.hooks["checkpoint"].append(lambda t: (_ for _ in ()).throw(Killed()))
    with pytest.raises(Killed):
        trainer.train()
    assert main(["train", "--resume", str(trainer.run_dir), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == 128
    assert main(["train", "--resume", "no/such/run"]) == 2


def _trainer(algo, n=2, extra=()):
    return Trainer(compose(f"{algo}_{n}v{n}", TINY + list(extra)))


def _fill(trainer, steps=16):
    with torch.no_grad():
        td = trainer.env.rollout(steps, trainer.explore, break_when_any_done=False)
    trainer.buffer.extend(td)


@pytest.mark.parametrize("algo", ["itd3", "maddpg"])
def test_parameters_are_per_agent(algo):
    tr = _trainer(algo, 3, ["algo.share_params=false"])  # the paper's one network per agent
    _fill(tr)
    for _ in range(4):
        tr.update()
    obs = torch.randn(1, tr.info["obs_dim"]).expand(3, -1)  # the same input for every agent
    with torch.no_grad():
        out = tr.actor.module(obs.unsqueeze(0))[0]
    assert not torch.allclose(out[0], out[1]) and not torch.allclose(out[1], out[2])
    # and the stacked weights are agent-major with one slice per agent
    w = tr.actor.module.net[0].weight
    assert w.shape[0] == 3 and not torch.equal(w[0], w[1])


def _flat(tdp):
    return {k: v.detach().clone() for k, v in tdp.items(True, True)}


@pytest.mark.parametrize("algo", ["itd3", "iddpg"])
def test_target_networks_soft_update(algo):
    tr = _trainer(algo)
    _fill(tr)
    tau = tr.cfg.trainer.tau
    m = tr.learner.loss.module
    names = [n for n in ("actor_network_params", "qvalue_network_params", "value_network_params")
             if hasattr(m, n)]
    assert len(names) == 2
    before = {n: _flat(getattr(m, "target_" + n)) for n in names}
    for _ in range(tr.learner.loss.policy_delay - 1):  # TD3: no target move before the delayed step
        tr.update()
        for n in names:
            after = _flat(getattr(m, "target_" + n))
            assert all(torch.equal(after[k], before[n][k]) for k in after)
    tr.update()
    for n in names:
        src, got = _flat(getattr(m, n)), _flat(getattr(m, "target_" + n))
        for k in got:
            expect = before[n][k] * (1 - tau) + src[k] * tau
            assert torch.allclose(got[k], expect, atol=1e-7), (n, k)
        assert any(not torch.equal(got[k], before[n][k]) for k in got)


@pytest.mark.parametrize("n", [2, 5])
@pytest.mark.parametrize("name", ["local", "global"])
def test_critic_input_shapes(name, n):
    cfg = compose(f"itd3_{n}v{n}", TINY)
    tr = Trainer(cfg)
    info = env_info(tr.env)
    builder = CRITIC_INPUTS[name](info, cfg)
    td = tr.env.reset()
    td = tr.env.rand_action(td)
    x = builder(td)["defenders", "critic_input"]
    obs_dim, S, A = info["obs_dim"], info["state_dim"], info["action_dim"]
    assert obs_dim == 3 * n + 9 + 2  # the paper's layout and the own turn rate
    expect = obs_dim + A if name == "local" else S + n * A
    assert builder.out_dim == expect
    assert x.shape == (4, n, expect)
    if name == "global":  # every agent sees the same state and joint action
        assert torch.equal(x[:, 0], x[:, -1])
        assert torch.equal(x[..., S:][:, 0], td["defenders", "action"].flatten(-2))


def _stock_td3(m, tr):
    """TorchRL's own TD3Loss with ``m``'s parameters, keys, mask and TD(0) target."""
    from torchrl.objectives import TD3Loss, ValueEstimators

    stock = TD3Loss(m.actor_network, m.qvalue_network, action_spec=tr.info["action_spec"],
                    num_qvalue_nets=m.num_qvalue_nets, policy_noise=m.policy_noise,
                    noise_clip=m.noise_clip, loss_function=m.loss_function)
    stock.load_state_dict(m.state_dict())
    k = m.tensor_keys
    stock.set_keys(action=k.action, state_action_value=k.state_action_value, reward=k.reward,
                   done=k.done, terminated=k.terminated)
    stock.loss_mask_key = m.loss_mask_key
    stock.make_value_estimator(ValueEstimators.TD0, gamma=tr.cfg.trainer.gamma)
    return stock


@pytest.mark.parametrize("vmap", [False, True])
@pytest.mark.parametrize("algo", ["itd3", "matd3", "emfac", "hatd3"])
def test_td3_losses_equal_torchrl_td3_loss(algo, vmap):
    """The project's TD3 loss (critic input built once, Q1-only actor loss), with the twin
    critics one after the other (the default) or in one vmap (TorchRL's default), is
    TorchRL's TD3Loss within float rounding: the value loss, its metadata and gradients, the
    actor loss."""
    team = ["algo.loss=td3_team", "algo.critic_input=global"] if algo == "hatd3" else []
    extra = [f"algo.vmap_critics={str(vmap).lower()}"]
    tr = _trainer(algo, 3, extra + (team or ["algo.mask_done_agents=true"]))
    _fill(tr)
    m = tr.learner.loss.module
    assert m.split and m.deactivate_vmap is not vmap
    stock = _stock_td3(m, tr)
    td = tr.buffer.sample()
    if team:  # the team critic's targets
        from emfac.losses.team import add_team_targets
        td = add_team_targets(td)
    torch.manual_seed(5)
    ours, meta = m.value_loss(td)
    torch.manual_seed(5)
    theirs, stock_meta = stock.value_loss(td)
    torch.testing.assert_close(ours, theirs)
    for key in ("pred_value", "next_state_value", "target_value"):
        torch.testing.assert_close(meta[key], stock_meta[key])
    g1 = torch.autograd.grad(ours, list(m.qvalue_network_params.values(True, True)))
    torch.manual_seed(5)
    g2 = torch.autograd.grad(stock.value_loss(td)[0],
                             list(stock.qvalue_network_params.values(True, True)))
    for a, b in zip(g1, g2, strict=True):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(m.actor_loss(td)[0], stock.actor_loss(td)[0])


def test_a_checkpoint_of_another_recipe_is_refused_clearly():
    trainer = start_run(compose("itd3_2v2", TINY + ["run.id=a"]))
    trainer.train()
    other = Trainer(compose("matd3_2v2", TINY), trainer.run_dir)
    with pytest.raises(RuntimeError, match="does not fit the networks of 'matd3_2v2'"):
        other.load_checkpoint()


@pytest.mark.parametrize("algo", ["itd3", "iddpg"])
def test_done_agent_mask_keeps_done_rows_out_of_both_losses(algo):
    """With algo.mask_done_agents, a row whose defender was done when it acted changes
    neither loss; without it, it does."""
    from emfac.replay import ACTING_KEY

    def losses(mask, poison):
        torch.manual_seed(0)
        tr = _trainer(algo, 3, [f"algo.mask_done_agents={str(mask).lower()}",
                                "env.kwargs.max_steps=400"])  # long enough for breaches
        with torch.no_grad():
            td = tr.env.rollout(80, tr.explore, break_when_any_done=False)
        tr.buffer.store_acting = True  # the flag itself, in both cases
        tr.buffer.extend(td)
        torch.manual_seed(1)
        batch = tr.buffer.sample(512)
        acting = batch.get(ACTING_KEY)
        if poison:  # what a done row holds must not matter to a masked loss
            r = batch.get(("next", "defenders", "reward"))
            batch.set(("next", "defenders", "reward"), torch.where(acting, r, r + 100.0))
        torch.manual_seed(2)
        value = tr.learner.loss.value_loss(batch.clone())
        torch.manual_seed(2)
        actor = tr.learner.loss.actor_loss(batch.clone())
        return value.item(), actor.item(), acting

    v0, a0, acting = losses(True, poison=False)
    assert 0 < (~acting).sum() < acting.numel()  # the rollout has done rows, not only
    v1, a1, _ = losses(True, poison=True)
    assert v1 == pytest.approx(v0, rel=1e-6) and a1 == pytest.approx(a0, rel=1e-6)
    u0, _, _ = losses(False, poison=False)
    u1, _, _ = losses(False, poison=True)
    assert u1 > 10 * u0


@pytest.mark.parametrize("algo,extra", [
    ("itd3", []), ("iddpg", []),
    ("hatd3", ["algo.loss=td3_team", "algo.critic_input=global"]),  # one team critic
])
def test_an_n_step_target_discounts_the_bootstrap_by_gamma_to_the_k(algo, extra):
    """With trainer.n_step=3 the critic's target is the stored k-step reward plus
    gamma ** k (not gamma) times the bootstrap, per agent and for a team critic."""
    from emfac.losses.team import add_team_targets
    from emfac.replay import STEPS_KEY, TEAM_STEPS_KEY

    tr = _trainer(algo, 3, ["trainer.n_step=3", "env.kwargs.max_steps=60", *extra])
    _fill(tr, steps=40)
    batch = tr.buffer.sample(256)
    est = tr.learner.loss.module.value_estimator
    if "algo.loss=td3_team" in extra:
        batch, steps = add_team_targets(batch), batch.get(TEAM_STEPS_KEY)
    else:
        steps = batch.get(STEPS_KEY)
    keys = est.tensor_keys
    reward = batch.get(("next", keys.reward))
    terminated = batch.get(("next", keys.terminated)).float()
    target = est.value_estimate(batch, next_value=torch.full_like(reward, 2.0))
    gamma = tr.cfg.trainer.gamma
    assert set(steps.unique().tolist()) >= {1.0, 3.0}
    assert torch.allclose(target, reward + 2.0 * gamma ** steps * (1 - terminated), atol=1e-5)
    tr.update()  # a whole update runs on the n-step sample


def test_emfac_with_n_step_returns_trains_its_representation_on_one_step():
    from emfac.replay import ONE_STEP

    tr = _trainer("emfac", 3, ["trainer.n_step=3", "env.kwargs.max_steps=60"])
    assert tr.buffer.keep_one_step
    rep = tr.learner.representation
    assert rep.keys["next_obs"][0] == ONE_STEP and rep.keys["reward"][0] == ONE_STEP
    _fill(tr, steps=40)
    out = tr.update()
    assert {"loss_state_decoder", "loss_reward_decoder"} <= set(out)
    plain = _trainer("itd3", 3, ["trainer.n_step=3"])
    assert not plain.buffer.keep_one_step  # only a learner that reads one step keeps it


def test_acting_flag_is_the_defender_live_at_the_step_start():
    from emfac.replay import ACTING_KEY, ObsOnceReplay

    tr = _trainer("itd3", 3, ["env.kwargs.max_steps=400"])
    with torch.no_grad():
        td = tr.env.rollout(80, tr.explore, break_when_any_done=False)
    buf = ObsOnceReplay(1000, 16, 80, 3, store_acting=True)
    buf.extend(td)
    stored = buf.transitions[:]
    flat = td.reshape(-1)
    assert torch.equal(stored.get(ACTING_KEY), ~flat.get(("defenders", "done")))
    assert (~stored.get(ACTING_KEY)).any()
    # a done defender's reward is zero: the rows the mask removes carry nothing
    r = stored.get(("next", "defenders", "reward"))
    assert (r[~stored.get(ACTING_KEY)] == 0).all()


def _doc_block(name: str) -> str:
    text = (Path(__file__).parents[1] / "docs" / "trainer.md").read_text()
    block = text.split(f"<!-- example:{name} -->")[1].split(f"<!-- /example:{name} -->")[0]
    return block.split("\n", 2)[2].rsplit("```", 1)[0]  # inside the code fence


def test_the_documented_example_algorithm_trains(tmp_path, monkeypatch):
    """docs/trainer.md, *Adding an algorithm*: its learner and recipe, as a user adds them."""
    import shutil

    from emfac import registry

    recipes = tmp_path / "recipes"
    shutil.copytree(Path(__file__).parents[1] / "recipes", recipes)
    (recipes / "algorithms" / "td3_warmup.yaml").write_text(_doc_block("recipe"))
    monkeypatch.setenv("EMFAC_RECIPES", str(recipes))
    scope = {}
    try:
        exec(_doc_block("learner"), scope)  # noqa: S102 (the documented code, as a user runs it)
        tr = Trainer(compose("td3_warmup_2v2", [
            "env.num_envs=2", "trainer.batch_size=8", "trainer.progress=false"]))
        assert isinstance(tr.learner, scope["WarmupTD3"])
        tr.learner.warmup = 4
        with torch.no_grad():
            tr.buffer.extend(tr.env.rollout(8, tr.explore, break_when_any_done=False))
        actor = [p.detach().clone() for p in tr.learner.loss.actor_params]
        for _ in range(4):
            tr.update()
        assert all(torch.equal(a, p) for a, p in zip(actor, tr.learner.loss.actor_params))
        for _ in range(2):
            out = tr.update()
        assert out["loss_actor"] != 0 and tr.updates == 6
        assert not all(torch.equal(a, p) for a, p in zip(actor, tr.learner.loss.actor_params))
    finally:
        registry.LEARNERS._entries.pop("td3_warmup", None)


def test_a_fingerprint_run_is_reproducible(tmp_path):
    """benchmarks.fingerprint: the same short run gives the same fingerprint, bit for bit."""
    from benchmarks.fingerprint import fingerprint

    a = fingerprint("itd3_2v2", (), tmp_path / "a")
    b = fingerprint("itd3_2v2", (), tmp_path / "b")
    assert a == b and a["updates"] == 448 and len(a["actor_sha256"]) == 64
    assert len(a["metrics"]) == 1 + 4  # the header and one row per 2 048 frames


def test_the_revision_benchmark_runs_a_revision_beside_this_checkout():
    """benchmarks.revisions: a revision is exported once and measured in its own tree (its
    children import that tree's code); an unknown revision is refused in one line."""
    import subprocess

    from benchmarks import revisions

    tree = revisions.export("HEAD")
    assert (tree / "emfac" / "trainer.py").exists() and tree.parent.name == ".bench"
    assert revisions.export("HEAD") == tree  # exported once
    case = {"recipe": "itd3_2v2", "overrides": ["env.num_envs=2", "trainer.batch_size=8"],
            "warmup": 1, "reps": 2}
    for t in (tree, revisions.ROOT):
        assert revisions.measure(t, "update", case) > 0
        assert revisions.measure(t, "env", {"n": 2, "batch": 2, "reps": 2}) > 0
    probe = subprocess.run(
        [sys.executable, "-c", "import emfac; print(emfac.__file__)"], capture_output=True,
        text=True, check=True, cwd=tree,
        env={**os.environ, "PYTHONPATH": f"{tree / 'envs'}{os.pathsep}{tree}"})
    assert str(tree) in probe.stdout
    with pytest.raises(SystemExit, match="no such revision"):
        revisions.export("no-such-revision")


@pytest.mark.parametrize("recipe,extra", [
    ("itd3_3v3", []), ("matd3_3v3", []), ("hatd3_3v3", []), ("mtmfac_3v3", []),
    ("emfac_3v3", []), ("emfac_3v3", ["algo.emfac.freeze_after=0"]), ("dagger_3v3", [])])
def test_an_update_never_waits_for_the_host(recipe, extra):
    """The CPU stand-in for a GPU's synchronisation: every update (the critic step, TD3's
    delayed actor step and target update, EMFAC's representation step, the replay's frozen
    attention weights) runs without reading a tensor's value back to Python (the
    ``_local_scalar_dense`` behind ``.item()``, ``bool(tensor)``, ``int(tensor)``), which on
    a GPU would stall the queue once per call. The metrics stay tensors."""
    from torch.utils._python_dispatch import TorchDispatchMode

    class NoHostReads(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            # torch.optim keeps a non-fused optimiser's step count on the host by design
            if func is torch.ops.aten._local_scalar_dense.default and not any(
                    "torch/optim/" in f.filename for f in traceback.extract_stack()):
                raise AssertionError("a tensor's value was read back to the host")
            return func(*args, **(kwargs or {}))

    tr = _trainer(recipe.rsplit("_", 1)[0], 3, extra)
    _fill(tr)
    batches = tr.buffer.sample_many(4)
    with NoHostReads():
        for td in batches:  # TD3's delayed actor step and target update included
            out = tr.learner.update(td)
            assert out and all(isinstance(v, torch.Tensor) for v in out.values())


def test_a_run_stopped_between_updates_makes_them_up_when_resumed():
    """A stop inside a batch's updates saves the updates still owed; the resumed run does them
    first, so it ends with the updates of a run that was never stopped."""
    ref = start_run(compose("itd3_2v2", TINY + ["run.id=ref", "trainer.updates_per_batch=3"]))
    ref.train()
    trainer = start_run(compose("itd3_2v2", TINY + ["run.id=cut", "trainer.updates_per_batch=3"]))
    update = trainer.update

    def update_then_stop(td):  # the signal arrives during the second batch's first update
        out = update(td)
        if trainer.updates == 4:
            trainer.stop_requested = True
        return out

    trainer.update = update_then_stop
    with pytest.raises(Interrupted):
        trainer.train()
    assert trainer.updates == 4 and trainer.updates_owed == 2
    resumed = resume_run(trainer.run_dir)
    summary = resumed.train(resume=True)
    assert summary["frames"] == 128
    assert summary["updates"] == ref.updates == 12  # 4 learning batches of 3
