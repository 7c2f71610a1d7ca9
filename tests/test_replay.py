"""ObsOnceReplay: every sample is a transition the collector saw, observation for observation."""
import torch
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
