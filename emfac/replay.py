"""Replay memory that stores every observation once.

A collected batch of shape ``(E, T)`` holds ``obs[t]`` at the root and ``obs[t+1]`` under
``"next"``; within one game ``next obs[t] == obs[t+1]`` except where an episode ended (the
next root observation is then the reset one) and at the last step of the batch. Storing
both copies doubles the footprint (about 6.5 GB at 50 per side for 1e5 frames), so this
memory keeps two TorchRL ``LazyTensorStorage`` rings:

* ``frames``: one observation entry per collected frame plus one extra entry for each
  episode end and each batch end (so ``1 + 1/T + done rate`` entries per transition);
* ``transitions`` (a TorchRL ``ReplayBuffer`` with uniform sampling): action, reward,
  done, terminated and the two global indices of its observation and next observation.

Observation indices are global counters (position = index mod capacity). A transition
whose observation has already been overwritten in the frame ring is never returned (it is
redrawn); with the default margin this does not happen unless episodes are shorter than
about 20 steps. TorchRL's own ``Collector(compact_obs=True)`` + ``NextStateReconstructor``
does not fit uniform replay: with a random sampler the reconstructed next observation is
mostly NaN, and it drops the terminal observation a truncated episode bootstraps from.

N-step returns (``n_step > 1``; Sutton, 1988): a stored transition's reward is the discounted
sum of the agent's next ``k <= n_step`` rewards and its next observation the one ``k`` steps
ahead, where the window of ``k`` steps stops at the game's end, at the batch's end (the next
batch is not here yet) and, for each agent, at its own done: an agent's sum takes no reward
after its done step, its ``done`` / ``terminated`` are those of that step, so a defender that
captured at ``t + 1`` is not bootstrapped from ``t + k``. ``k`` is stored under ``STEPS_KEY``
(per agent) and ``TEAM_STEPS_KEY`` (per transition), where TorchRL's TD(0) estimator reads it
to discount the bootstrap by ``gamma ** k`` (``steps_to_next_obs``). With ``keep_one_step``
the one-step reward and next observation stay under ``ONE_STEP`` (EMFAC's representation loss
models one step of the game, whatever the critic's target).

Observation features (``add_obs_feature(key, fn)``): a fixed function of a stored
observation (for example the attention weights of a frozen f_att) computed at most once per
stored observation, lazily when a sample first needs it, kept beside the frame ring, and
returned under ``key`` and ``("next", key)`` in every sample. A frame's entry is recomputed
after the ring overwrites it. Registering is a promise that ``fn`` does not change.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import RandomSampler

OBS_KEYS = (("defenders", "observation"), "state")
NEXT_KEYS = (("defenders", "reward"), ("defenders", "done"), ("defenders", "terminated"))
ROOT_KEYS = (("defenders", "action"),)
ACTING_KEY = ("defenders", "acting")
"""(..., n, 1) bool: the defender was live when it acted (not done at the step's start)."""
STEPS_KEY = ("defenders", "steps_to_next_obs")
"""(..., n, 1) float: how many steps ahead the stored next observation is (n-step returns)."""
TEAM_STEPS_KEY = "steps_to_next_obs"
"""(..., 1) float: the same, per transition (a team critic's rows)."""
ONE_STEP = "one_step"
"""The one-step reward and next observation of an n-step transition (``keep_one_step``)."""


def n_step_transitions(batch: TensorDict, n_step: int, gamma: float) -> dict:
    """The n-step targets of a collected batch ``(E, T)`` (see the module doc).

    Returns ``reward``, ``done``, ``terminated`` (shaped as the batch's ``("next",
    "defenders", ...)`` entries, ``(E, T, n, 1)``), ``steps`` (``(E, T)`` long, ``k`` in ``1
    .. n_step``) and ``last`` (``(E, T)`` long: the step ``t + k - 1`` whose next observation
    the transition bootstraps from).

    >>> import torch
    >>> from tensordict import TensorDict
    >>> r = torch.tensor([1.0, 2.0, 4.0]).reshape(1, 3, 1, 1)
    >>> d = torch.tensor([False, True, True]).reshape(1, 3, 1, 1)
    >>> b = TensorDict({"next": {("defenders", "reward"): r, ("defenders", "done"): d,
    ...                          ("defenders", "terminated"): d,
    ...                          "done": torch.zeros(1, 3, 1, dtype=torch.bool)}}, [1, 3])
    >>> out = n_step_transitions(b, 3, 0.5)  # the agent is done at the second step
    >>> out["reward"].flatten().tolist()  # 1 + 0.5 * 2: its sum stops at its done step
    [2.0, 2.0, 4.0]
    >>> out["steps"].flatten().tolist()  # the game's windows, cut by the batch's end
    [3, 2, 1]
    """
    nxt = batch.get("next")
    reward = nxt.get(("defenders", "reward"))
    agent_done = nxt.get(("defenders", "done"))
    agent_terminated = nxt.get(("defenders", "terminated"))
    E, T = batch.shape
    game_done = nxt.get("done").reshape(E, T)
    t = torch.arange(T, device=reward.device)
    ret = torch.zeros_like(reward)
    done, terminated = torch.zeros_like(agent_done), torch.zeros_like(agent_terminated)
    steps = torch.zeros(E, T, dtype=torch.long, device=reward.device)
    in_game = torch.ones(E, T, dtype=torch.bool, device=reward.device)  # no game end so far
    live = torch.ones_like(agent_done)  # the agent not done so far in the window
    for j in range(n_step):
        src = (t + j).clamp(max=T - 1)
        valid = in_game & (t + j < T)
        counts = valid.reshape(E, T, *(1,) * (reward.ndim - 2)) & live
        ret = ret + torch.where(counts, reward[:, src] * gamma ** j, torch.zeros_like(ret))
        done = done | (counts & agent_done[:, src])
        terminated = terminated | (counts & agent_terminated[:, src])
        steps = steps + valid
        live = live & ~agent_done[:, src]
        in_game = valid & ~game_done[:, src]
    return {"reward": ret, "done": done, "terminated": terminated, "steps": steps,
            "last": t + steps - 1}


class ObsOnceReplay:
    def __init__(self, capacity: int, batch_size: int, steps_per_batch: int,
                 n_agents: int, margin: float = 0.05, store_acting: bool = False,
                 extra_keys: tuple = (), n_step: int = 1, gamma: float | None = None,
                 keep_one_step: bool = False, device="cpu", obs_dtype=torch.float32):
        self.capacity = int(capacity)
        # the frame ring's floating-point entries (and observation features) are stored in
        # this dtype and returned as float32: float16 halves the largest part of the replay
        self.obs_dtype = obs_dtype
        self.device = torch.device(device)  # both rings and every sample live here
        self.store_acting = store_acting  # keep ACTING_KEY (the losses' done-agent mask)
        self.extra_keys = tuple(extra_keys)  # more root keys to keep (a teacher's action)
        self.n_step = int(n_step)
        if self.n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        if self.n_step > 1 and gamma is None:
            raise ValueError("n_step > 1 discounts the window's rewards: give gamma")
        self.gamma = None if gamma is None else float(gamma)
        self.keep_one_step = bool(keep_one_step) and self.n_step > 1
        self.batch_size = int(batch_size)
        self.n_agents = n_agents
        self.obs_capacity = math.ceil(capacity * (1 + 1 / steps_per_batch + margin))
        self.features: dict = {}  # key -> _ObsFeature
        self.clear()

    def clear(self) -> None:
        """Empty both rings (the registered observation features stay registered)."""
        self.frames = LazyTensorStorage(self.obs_capacity, device=self.device)
        self.transitions = ReplayBuffer(
            storage=LazyTensorStorage(self.capacity, device=self.device), sampler=RandomSampler(),
        )
        self.obs_written = 0  # global index of the next observation entry
        self.transitions_written = 0  # global index of the next transition
        for feature in self.features.values():
            feature.valid[:] = False

    def __len__(self) -> int:
        return len(self.transitions)

    def _stored(self, td: TensorDict) -> TensorDict:
        if self.obs_dtype == torch.float32:
            return td
        return td.apply(lambda x: x.to(self.obs_dtype) if x.is_floating_point() else x)

    def _read(self, positions: torch.Tensor) -> TensorDict:
        td = self.frames.get(positions)
        if self.obs_dtype == torch.float32:
            return td
        return td.apply(lambda x: x.float() if x.is_floating_point() else x)

    def bytes_at_capacity(self, frame: TensorDict, feature_bytes: int = 0) -> int:
        """The bytes both rings hold when full, from one collected ``frame`` (batch ``()``,
        with ``"next"``); ``feature_bytes``: the observation features' bytes per stored
        observation in float32 (they are stored in ``obs_dtype`` too)."""
        one = frame.reshape(1, 1).clone()
        obs_entry = self._stored(one.select(*OBS_KEYS, strict=False)).bytes()
        # a key that a labeler writes (a teacher's action) is not in an environment's frame:
        # counted at the action's size
        for key in self.extra_keys:
            if key not in one.keys(True):
                one.set(key, torch.zeros_like(one.get(ROOT_KEYS[0])))
        index = torch.zeros(1, dtype=torch.long, device=one.device)
        transition = self._transition(one, index, index).bytes()
        scale = torch.tensor([], dtype=self.obs_dtype).element_size() / 4
        return int(self.obs_capacity * (obs_entry + feature_bytes * scale)
                   + self.capacity * transition)

    def _write_obs(self, obs: TensorDict) -> torch.Tensor:
        obs = self._stored(obs)
        k = obs.shape[0]
        gidx = torch.arange(self.obs_written, self.obs_written + k, device=self.device)
        self.frames.set(gidx % self.obs_capacity, obs)
        self.obs_written += k
        for feature in self.features.values():
            feature.valid[gidx % self.obs_capacity] = False
        return gidx

    def add_obs_feature(self, key, fn) -> None:
        """Return ``fn(frames)`` under ``key`` (and ``("next", key)``) in every sample.

        ``fn`` maps a TensorDict of stored observation entries (batch ``(k,)``, the keys of
        ``OBS_KEYS``) to a tensor ``(k, ...)``; it runs without grad, once per stored entry.
        """
        self.features[key] = _ObsFeature(fn, self.obs_capacity, self.device)

    def extend(self, batch: TensorDict) -> None:
        """Add a collector batch of shape ``(E, T)`` (time last)."""
        batch = batch.to(self.device)
        E, T = batch.shape
        cur = batch.select(*OBS_KEYS).reshape(E * T)
        nxt = batch["next"].select(*OBS_KEYS).reshape(E * T)
        need = batch.get(("next", "done")).reshape(E, T).clone()
        need[:, -1] = True  # the next batch's first observation is not in this batch
        need = need.reshape(E * T)
        g_cur = self._write_obs(cur)
        g_next = g_cur + 1
        g_next[need] = self._write_obs(nxt[need])
        self.transitions.extend(self._transition(batch, g_cur, g_next))
        self.transitions_written += E * T

    def _transition(self, batch: TensorDict, g_cur: torch.Tensor,
                    g_next: torch.Tensor) -> TensorDict:
        """The stored transitions of ``batch`` ``(E, T)``, whose observations went to the
        global indices ``g_cur`` and their next ones to ``g_next`` (``(E * T,)``)."""
        E, T = batch.shape
        tr = batch.select(*ROOT_KEYS, *self.extra_keys,
                          *[("next", *k) for k in NEXT_KEYS]).reshape(E * T)
        if self.store_acting:
            done = batch.get(("defenders", "done"))
            tr.set(ACTING_KEY, ~done.reshape(E * T, *done.shape[2:]))
        if self.n_step > 1:
            if self.keep_one_step:
                tr.set((ONE_STEP, "defenders", "reward"), tr.get(("next", "defenders", "reward")))
                tr.set("one_step_index", g_next.clone())
            multi = n_step_transitions(batch, self.n_step, self.gamma)
            for key in ("reward", "done", "terminated"):
                value = multi[key]
                tr.set(("next", "defenders", key), value.reshape(E * T, *value.shape[2:]))
            steps = multi["steps"].reshape(E * T, 1).to(torch.float32)
            tr.set(TEAM_STEPS_KEY, steps)
            per_agent = tr.get(("next", "defenders", "reward")).shape
            tr.set(STEPS_KEY, steps.reshape(E * T, *(1,) * (len(per_agent) - 1))
                   .expand(per_agent).clone())
            g_next = g_next.reshape(E, T).gather(1, multi["last"]).reshape(E * T)
        tr.set("obs_index", g_cur)
        tr.set("next_index", g_next)
        return tr

    def _valid(self, tr: TensorDict) -> torch.Tensor:
        return tr["obs_index"] >= self.obs_written - self.obs_capacity

    def sample_many(self, k: int) -> list[TensorDict]:
        """``k`` independent uniform minibatches from one draw (less per-call overhead)."""
        if k <= 0:
            return []
        return list(self.sample(k * self.batch_size).split(self.batch_size))

    def sample(self, batch_size: int | None = None) -> TensorDict:
        bs = batch_size or self.batch_size
        tr = self.transitions.sample(bs)
        ok = self._valid(tr)
        if not bool(ok.all()):  # rare: the oldest frames were overwritten
            tr = tr[ok]
            for _ in range(100):
                extra = self.transitions.sample(bs)
                tr = torch.cat([tr, extra[self._valid(extra)]])
                if tr.shape[0] >= bs:
                    break
            tr = tr[:bs]
        pos, next_pos = tr["obs_index"] % self.obs_capacity, tr["next_index"] % self.obs_capacity
        obs = self._read(pos)
        nxt = self._read(next_pos)
        out = tr.exclude("obs_index", "next_index", "one_step_index")
        out.update(obs)
        out["next"].update(nxt)
        if self.keep_one_step:
            out[ONE_STEP].update(self._read(tr["one_step_index"] % self.obs_capacity))
        for key, feature in self.features.items():
            feature.fill(self._read, torch.cat([pos, next_pos]), self.obs_dtype)
            out.set(key, feature.values[pos].float())
            out["next"].set(key, feature.values[next_pos].float())
        return out

    # -- checkpointing (nested dicts of tensors: loadable with weights_only=True) ----------
    def state_dict(self) -> dict:
        """Every row of both rings, as one chunk (:meth:`rows_since`)."""
        return self.rows_since(None)

    def marks(self) -> dict:
        """How far each ring has been written: global counters, for :meth:`rows_since`."""
        return {"obs": self.obs_written, "transitions": self.transitions_written}

    def rows_since(self, marks: dict | None) -> dict:
        """The rows both rings received after ``marks`` (``None``: all of them), at most one
        ring's capacity each: a chunk that :meth:`load_chunks` replays after the chunks
        before it. Nested dicts of tensors, loadable with ``weights_only=True``."""
        start = marks or {"obs": 0, "transitions": 0}
        return {
            "format": 3, "obs_capacity": self.obs_capacity, "capacity": self.capacity,
            "from": dict(start), "to": self.marks(),
            "frames": _rows(self.frames, start["obs"], self.obs_written, self.obs_capacity),
            "transitions": _rows(self.transitions.storage, start["transitions"],
                                 self.transitions_written, self.capacity),
            "writer": self.transitions.writer.state_dict(),
        }

    def load_chunks(self, chunks: list[dict]) -> None:
        """Both rings as the ``chunks`` (of :meth:`rows_since`, in the order written) left
        them. Each chunk must start where the one before it ended, and the first where every
        row before it has been overwritten since; otherwise ``ValueError``, rings empty."""
        self.clear()
        if not chunks:
            return
        last = chunks[-1]["to"]
        first = chunks[0]["from"]
        if (first["obs"] > max(0, last["obs"] - self.obs_capacity)
                or first["transitions"] > max(0, last["transitions"] - self.capacity)):
            raise ValueError(f"the replay's chunks begin at {first}, after rows that the "
                             f"chunks up to {last} still need")
        for before, chunk in zip([None, *chunks], chunks, strict=False):
            if chunk["obs_capacity"] != self.obs_capacity or chunk["capacity"] != self.capacity:
                raise ValueError("replay buffer capacity changed since the checkpoint")
            if before is not None and chunk["from"] != before["to"]:
                raise ValueError(f"a replay chunk begins at {chunk['from']}, not where the "
                                 f"one before ended ({before['to']})")
            stored = (chunk["transitions"] or {}).get("data", {})
            if self.store_acting and stored and "acting" not in stored.get("defenders", {}):
                raise ValueError("the buffer was saved without the done-agent flag")
        for chunk in chunks:
            for storage, rows, cap in ((self.frames, chunk["frames"], self.obs_capacity),
                                       (self.transitions.storage, chunk["transitions"],
                                        self.capacity)):
                if rows is not None:
                    at = torch.arange(rows["start"], rows["start"] + rows["n"],
                                      device=self.device) % cap
                    storage.set(at, TensorDict(rows["data"], batch_size=[rows["n"]]))
        self.transitions.writer.load_state_dict(chunks[-1]["writer"])
        self.obs_written, self.transitions_written = last["obs"], last["transitions"]

    def load_state_dict(self, sd: dict) -> None:
        """A whole replay: one chunk (:meth:`state_dict`), or the files written before the
        chunks (format 2: each ring's filled positions from 0; format 1: whole storages)."""
        fmt = sd.get("format", 1)
        if fmt == 2:  # position p is row p: one chunk that starts at global index 0
            # the writer's count of every transition written (its cursor is this mod capacity)
            filled = (sd["transitions"] or {}).get("n", 0)
            written = {"obs": sd["obs_written"],
                       "transitions": int(sd["writer"].get("_write_count", filled))}
            sd = {**sd, "from": {"obs": 0, "transitions": 0}, "to": written,
                  **{k: None if sd[k] is None else {"start": 0, **sd[k]}
                     for k in ("frames", "transitions")}}
        if fmt != 1:
            self.load_chunks([sd])
            return
        if sd["obs_capacity"] != self.obs_capacity or sd["capacity"] != self.capacity:
            raise ValueError("replay buffer capacity changed since the checkpoint")
        self.frames.load_state_dict(sd["frames"])
        self.transitions.load_state_dict(sd["transitions"])
        self.obs_written = sd["obs_written"]
        # the writer's count of every transition written (its cursor is this mod capacity)
        self.transitions_written = int(sd.get("writer", {}).get("_write_count",
                                                                len(self.transitions)))
        for feature in self.features.values():
            feature.valid[:] = False


def _rows(storage, start: int, stop: int, capacity: int) -> dict | None:
    """Rows ``start..stop`` (global indices) of a ring of ``capacity``, at most its last
    ``capacity``, gathered (a copy)."""
    start = max(start, stop - capacity)
    if stop <= start:
        return None
    at = torch.arange(start, stop, device=storage.device) % capacity
    return {"start": start, "n": stop - start, "data": storage.get(at).to_dict()}


class _ObsFeature:
    """``fn`` of each stored observation entry, computed on first use (see the module doc)."""

    def __init__(self, fn, capacity: int, device="cpu"):
        self.fn = fn
        self.values: torch.Tensor | None = None
        self.valid = torch.zeros(capacity, dtype=torch.bool, device=device)

    def fill(self, read, positions: torch.Tensor, dtype=torch.float32) -> None:
        """``read(positions)``: the stored observation entries there, as float32."""
        todo = positions[~self.valid[positions]].unique()
        if todo.numel() == 0:
            return
        with torch.no_grad():
            new = self.fn(read(todo))
        if self.values is None:
            self.values = new.new_zeros(self.valid.shape[0], *new.shape[1:], dtype=dtype)
        self.values[todo] = new.to(self.values.dtype)  # stored at the replay's dtype
        self.valid[todo] = True
