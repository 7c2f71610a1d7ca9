"""ObsOnceReplay: every sample is a transition the collector saw, observation for observation."""
import torch
from tensordict import TensorDict
from test_trainer_common import TINY, game  # noqa: F401

from emfac.recipes import compose
from emfac.replay import ObsOnceReplay
from emfac.trainer import Trainer

OBS = ("defenders", "observation")
ACTION = ("defenders", "action")


def _batches(steps, k, n=3):
    """``k`` batches ``(E, T)`` from TorchRL's Collector on the real game, as in training."""
    from torchrl.collectors import Collector

    tr = Trainer(compose(f"itd3_{n}v{n}", [*TINY, "env.kwargs.max_steps=12"]))
    E = int(tr.cfg.env.num_envs)
    c = Collector(tr.env, tr.explore, frames_per_batch=E * steps, total_frames=E * steps * k)
    out = [b.clone() for b in c]
    c.shutdown()
    assert out[0].shape == (E, steps)
    return tr, out


def _reference(batches):
    """action bytes -> (obs, next obs, reward) of every collected transition."""
    ref = {}
    for b in batches:
        flat = b.reshape(-1)
        for i in range(flat.shape[0]):
            ref[flat[i][ACTION].numpy().tobytes()] = (
                flat[i][OBS], flat[i]["next", *OBS], flat[i]["next", "defenders", "reward"])
    return ref


def _check(sample, ref):
    for i in range(sample.shape[0]):
        obs, nxt, rew = ref[sample[i][ACTION].numpy().tobytes()]
        assert torch.equal(sample[i][OBS], obs)
        assert torch.equal(sample[i]["next", *OBS], nxt)  # also across resets and batch ends
        assert torch.equal(sample[i]["next", "defenders", "reward"], rew)


def test_samples_are_collected_transitions_across_episode_and_batch_ends():
    _, batches = _batches(steps=8, k=4)  # episodes of 12 steps: ends inside and at batches
    buf = ObsOnceReplay(1000, 64, steps_per_batch=8, n_agents=3)
    for b in batches:
        buf.extend(b)
    assert len(buf) == sum(b.numel() for b in batches)
    assert any(bool(b["next", "done"].any()) for b in batches)  # it crosses episode ends
    _check(buf.sample(), _reference(batches))


def test_the_ring_overwrites_the_oldest_and_never_returns_a_stale_observation():
    _, batches = _batches(steps=8, k=6)
    E = batches[0].shape[0]
    buf = ObsOnceReplay(2 * E * 8, 64, steps_per_batch=8, n_agents=3)  # holds 2 of 6 batches
    for b in batches:
        buf.extend(b)
    _check(buf.sample(256), _reference(batches[-2:]))


def test_an_observation_feature_is_computed_once_per_stored_entry_and_after_overwrite():
    _, batches = _batches(steps=8, k=6)
    E = batches[0].shape[0]
    rows = []

    def feature(frames):  # any fixed function of the stored observation
        rows.append(frames.shape[0])
        return frames.get(OBS).sum(-1)

    buf = ObsOnceReplay(2 * E * 8, 64, steps_per_batch=8, n_agents=3)
    buf.add_obs_feature(("defenders", "obs_sum"), feature)
    for b in batches[:2]:
        buf.extend(b)
    for _ in range(20):
        s = buf.sample()
        torch.testing.assert_close(s["defenders", "obs_sum"], s[OBS].sum(-1))
        torch.testing.assert_close(s["next", "defenders", "obs_sum"], s["next", *OBS].sum(-1))
    assert sum(rows) <= buf.obs_written  # each stored entry at most once
    for b in batches[2:]:  # the ring wraps: overwritten entries are computed again
        buf.extend(b)
    for _ in range(5):
        s = buf.sample()
        torch.testing.assert_close(s["defenders", "obs_sum"], s[OBS].sum(-1))
        torch.testing.assert_close(s["next", "defenders", "obs_sum"], s["next", *OBS].sum(-1))
    _check(s, _reference(batches[-2:]))


def _saved_size(buf, path):
    torch.save(buf.state_dict(), path)
    return path.stat().st_size


def test_a_saved_buffer_holds_only_its_filled_part_and_round_trips(tmp_path):
    _, batches = _batches(steps=8, k=6)
    E = batches[0].shape[0]
    empty = ObsOnceReplay(100 * E * 8, 64, steps_per_batch=8, n_agents=3)
    assert _saved_size(empty, tmp_path / "empty.pt") < 10_000
    for wrap in (False, True):  # a ring far from full, then one that has wrapped
        capacity = (100 if not wrap else 2) * E * 8
        buf = ObsOnceReplay(capacity, 64, steps_per_batch=8, n_agents=3)
        for b in batches[:2]:
            buf.extend(b)
        small = _saved_size(buf, tmp_path / "two.pt")
        for b in batches[2:]:
            buf.extend(b)
        size = _saved_size(buf, tmp_path / "six.pt")
        # unwrapped: six batches cost three times two; wrapped: the ring's size, no more
        assert size > 2.5 * small if not wrap else size < 1.5 * small
        loaded = ObsOnceReplay(capacity, 64, steps_per_batch=8, n_agents=3)
        loaded.load_state_dict(torch.load(tmp_path / "six.pt", weights_only=True))
        assert len(loaded) == len(buf) and loaded.obs_written == buf.obs_written
        ref = _reference(batches if not wrap else batches[-2:])
        _check(loaded.sample(256), ref)
        # and it goes on writing where the saved one would have
        buf.extend(batches[0])
        loaded.extend(batches[0])
        n = len(buf)  # past it the storage is uninitialised memory
        assert torch.equal(loaded.transitions._storage._storage["obs_index"][:n],
                           buf.transitions._storage._storage["obs_index"][:n])


def _same_rings(a, b) -> bool:
    """Both replays' rings hold the same rows, position by position."""
    for x, y in ((a.frames, b.frames), (a.transitions.storage, b.transitions.storage)):
        if len(x) != len(y):
            return False
        tx, ty = x.get(torch.arange(len(x))), y.get(torch.arange(len(y)))
        if not all(torch.equal(tx.get(k), ty.get(k)) for k in tx.keys(True, True)):
            return False
    return True


def test_chunks_saved_at_each_checkpoint_rebuild_the_ring_and_a_gap_is_refused():
    import pytest

    _, batches = _batches(steps=8, k=6)
    E = batches[0].shape[0]
    capacity = 2 * E * 8  # wraps after two batches: later chunks overwrite earlier ones
    buf = ObsOnceReplay(capacity, 64, steps_per_batch=8, n_agents=3)
    chunks, marks = [], None
    for b in batches:
        buf.extend(b)
        chunks.append(buf.rows_since(marks))
        marks = chunks[-1]["to"]
    assert chunks[1]["from"] == chunks[0]["to"] and chunks[1]["transitions"]["n"] == E * 8
    for first in (0, 3):  # every chunk, or only those the ring has not overwritten yet
        loaded = ObsOnceReplay(capacity, 64, steps_per_batch=8, n_agents=3)
        loaded.load_chunks(chunks[first:])
        assert (loaded.obs_written, loaded.transitions_written) == \
            (buf.obs_written, buf.transitions_written)
        assert _same_rings(loaded, buf)
        _check(loaded.sample(256), _reference(batches[-2:]))
        loaded.extend(batches[0])  # and it goes on writing where the saved one would have
    buf.extend(batches[0])
    assert _same_rings(loaded, buf)
    with pytest.raises(ValueError, match="not where the one before ended"):
        loaded.load_chunks([chunks[3], chunks[5]])
    with pytest.raises(ValueError, match="still need"):  # chunk 4's rows are in the ring
        loaded.load_chunks(chunks[5:])
    assert len(loaded) == 0  # a refused chain leaves the rings empty
    # a replay that keeps the done-agent flag refuses chunks saved without it, before writing
    acting = ObsOnceReplay(capacity, 64, steps_per_batch=8, n_agents=3, store_acting=True)
    with pytest.raises(ValueError, match="without the done-agent flag"):
        acting.load_chunks(chunks[3:])
    assert len(acting) == 0 and acting.obs_written == 0


# -- n-step returns --------------------------------------------------------------------------
def _nstep_reference(reward, agent_done, agent_term, game_done, n, gamma):
    """Per (e, t, i), by loops: the window runs until n steps, the batch's end or the game's
    end, and the agent's sum stops after its own done step."""
    E, T, N = reward.shape[:3]
    out = {"reward": torch.zeros(E, T, N), "done": torch.zeros(E, T, N, dtype=torch.bool),
           "terminated": torch.zeros(E, T, N, dtype=torch.bool),
           "steps": torch.zeros(E, T, dtype=torch.long)}
    for e in range(E):
        for t in range(T):
            k = 0
            while k < n and t + k < T:
                k += 1
                if game_done[e, t + k - 1]:
                    break
            out["steps"][e, t] = k
            for i in range(N):
                total = 0.0
                for j in range(k):
                    total += gamma ** j * float(reward[e, t + j, i])
                    if agent_done[e, t + j, i]:
                        out["done"][e, t, i] = True
                        out["terminated"][e, t, i] = bool(agent_term[e, t + j, i])
                        break
                out["reward"][e, t, i] = total
    return out


def test_n_step_targets_equal_a_loop_over_each_agents_own_window():
    from emfac.replay import n_step_transitions

    g = torch.Generator().manual_seed(0)
    E, T, N, n, gamma = 3, 11, 4, 3, 0.9
    reward = torch.randn(E, T, N, 1, generator=g)
    game_done = torch.rand(E, T, generator=g) < 0.15
    agent_done = torch.zeros(E, T, N, 1, dtype=torch.bool)
    agent_term = torch.zeros_like(agent_done)
    for e in range(E):  # sticky within a game, all done at the game's end, reset after it
        live, captured = torch.ones(N, dtype=torch.bool), torch.zeros(N, dtype=torch.bool)
        for t in range(T):
            ends = (torch.rand(N, generator=g) < 0.25) & live
            captured |= ends & (torch.rand(N, generator=g) < 0.5)  # others: spent, truncated
            live &= ~ends
            agent_term[e, t, :, 0] = captured
            agent_done[e, t, :, 0] = ~live | game_done[e, t]
            if game_done[e, t]:
                live[:], captured[:] = True, False
    batch = TensorDict({"next": {("defenders", "reward"): reward,
                                 ("defenders", "done"): agent_done,
                                 ("defenders", "terminated"): agent_term,
                                 "done": game_done[..., None]}}, [E, T])
    got = n_step_transitions(batch, n, gamma)
    ref = _nstep_reference(reward[..., 0], agent_done[..., 0], agent_term[..., 0], game_done,
                           n, gamma)
    assert torch.equal(got["steps"], ref["steps"])
    assert torch.equal(got["last"], torch.arange(T) + ref["steps"] - 1)
    assert torch.allclose(got["reward"][..., 0], ref["reward"], atol=1e-6)
    assert torch.equal(got["done"][..., 0], ref["done"])
    assert torch.equal(got["terminated"][..., 0], ref["terminated"])
    assert (ref["steps"] < n).any() and ref["done"].any() and ref["terminated"].any()
    # a defender done inside the window is not bootstrapped, the others' windows run on
    assert (ref["done"].any(-1) & ~ref["done"].all(-1)).any()
    one = n_step_transitions(batch, 1, gamma)
    assert torch.equal(one["reward"], reward) and torch.equal(one["done"], agent_done)


def test_an_n_step_sample_is_the_collected_window_k_steps_ahead():
    """On the real game, across game and batch ends: the sampled next observation is the one
    ``k`` steps after the observation, the reward the agent's discounted window."""
    from emfac.replay import ONE_STEP, STEPS_KEY, TEAM_STEPS_KEY

    n, gamma = 3, 0.9
    _, batches = _batches(steps=8, k=4)
    buf = ObsOnceReplay(1000, 64, steps_per_batch=8, n_agents=3, n_step=n, gamma=gamma,
                        keep_one_step=True)
    ref = {}
    for b in batches:
        buf.extend(b)
        nxt = b["next"]
        r = _nstep_reference(nxt["defenders", "reward"][..., 0], nxt["defenders", "done"][..., 0],
                             nxt["defenders", "terminated"][..., 0], nxt["done"][..., 0],
                             n, gamma)
        E, T = b.shape
        for e in range(E):
            for t in range(T):
                k = int(r["steps"][e, t])
                ref[b[e, t][ACTION].numpy().tobytes()] = (
                    b[e, t][OBS], b[e, t + k - 1]["next", *OBS], r["reward"][e, t], k,
                    b[e, t]["next", *OBS], b[e, t]["next", "defenders", "reward"])
    sample = buf.sample(256)
    ks = set()
    for i in range(sample.shape[0]):
        obs, nxt, rew, k, one_obs, one_rew = ref[sample[i][ACTION].numpy().tobytes()]
        assert torch.equal(sample[i][OBS], obs)
        assert torch.equal(sample[i]["next", *OBS], nxt)
        assert torch.allclose(sample[i]["next", "defenders", "reward"][:, 0], rew, atol=1e-6)
        assert (sample[i][STEPS_KEY] == k).all() and sample[i][TEAM_STEPS_KEY].item() == k
        assert torch.equal(sample[i][ONE_STEP, *OBS], one_obs)
        assert torch.equal(sample[i][ONE_STEP, "defenders", "reward"], one_rew)
        ks.add(k)
    assert ks == {1, 2, 3}  # full windows and windows cut by game and batch ends
