"""A run's files: atomic writes, checkpoint reading with a fallback, run folders.

Every file of a run is replaced atomically or flushed row by row, so a run killed at any
moment leaves the last complete version of each.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import torch

from emfac.errors import CheckpointError


def atomic_write(path: Path, data: bytes | str) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_torch_save(obj, path: Path, keep: Path | None = None) -> None:
    """Write ``path`` atomically; with ``keep``, the file it replaces is moved there first."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    if keep is not None and path.exists():
        os.replace(path, keep)
    os.replace(tmp, path)


def warn(msg: str) -> None:
    print(f"emfac: warning: {msg}", file=sys.stderr)


def reason(e: BaseException) -> str:
    text = (str(e).strip().splitlines() or [type(e).__name__])[0]
    return text if len(text) <= 120 else text[:117] + "..."


class BufferChunks:
    """A replay saved in chunks: ``checkpoints/buffer/<frames>.pt``, each holding the rows
    the replay received since the chunk before it (``ObsOnceReplay.rows_since``).

    A checkpoint writes one chunk, then ``last.pt``, so a run killed at any moment keeps
    the chunks that rebuild the replay of its last checkpoint, and a checkpoint costs the
    rows collected since the one before, not the whole replay. A chunk is deleted once the
    rings have overwritten all its rows as of the previous checkpoint (``prev.pt``'s replay
    does not need it either).
    """

    def __init__(self, ckpt_dir: Path):
        self.dir = Path(ckpt_dir) / "buffer"
        self.written: list[tuple[Path, dict]] = []  # (file, the marks it ends at), in order
        self.marks: dict | None = None  # where the last chunk ended; None: nothing saved

    def files(self) -> list[tuple[int, Path]]:
        """The chunk files on disk, by the frame count they were written at."""
        if not self.dir.exists():
            return []
        return sorted((int(f.stem), f) for f in self.dir.glob("*.pt") if f.stem.isdigit())

    def save(self, buffer, frames: int) -> None:
        chunk = buffer.rows_since(self.marks)
        self.dir.mkdir(parents=True, exist_ok=True)
        path = self.dir / f"{frames:012d}.pt"
        atomic_torch_save({"frames": frames, "chunk": chunk}, path)
        before = self.marks
        self.written.append((path, chunk["to"]))
        self.marks = chunk["to"]
        if before is not None:
            self._drop_overwritten(buffer, before)

    def _drop_overwritten(self, buffer, marks: dict) -> None:
        """Delete the oldest chunks whose rows are all overwritten in the replay at ``marks``."""
        while len(self.written) > 1:
            path, to = self.written[0]
            if (to["obs"] > marks["obs"] - buffer.obs_capacity
                    or to["transitions"] > marks["transitions"] - buffer.capacity):
                break
            path.unlink(missing_ok=True)
            self.written.pop(0)

    def load(self, buffer, frames: int) -> str | None:
        """Rebuild ``buffer`` as it was at the checkpoint of ``frames``; chunks written after
        that checkpoint are deleted. Returns why it could not (the buffer is then empty and
        every chunk deleted), or None."""
        kept = []
        for at, path in self.files():
            if at > frames:  # written after this checkpoint (a resume from prev.pt)
                path.unlink(missing_ok=True)
            else:
                kept.append((at, path))
        if not kept or kept[-1][0] != frames:
            why = (f"no chunk in {self.dir} was saved with the checkpoint's {frames} frames"
                   if kept else f"{self.dir} holds no chunk")
            self.clear()
            return why
        try:
            chunks = [torch.load(path, weights_only=True, mmap=True)["chunk"]
                      for _, path in kept]
            buffer.load_chunks(chunks)
        except Exception as e:  # noqa: BLE001 (any unreadable chunk means the same)
            buffer.clear()
            self.clear()
            return f"a chunk in {self.dir} is unreadable or does not fit ({reason(e)})"
        self.written = [(path, c["to"]) for (_, path), c in zip(kept, chunks, strict=True)]
        self.marks = chunks[-1]["to"]
        return None

    def clear(self) -> None:
        """Delete every chunk: the next save starts the chain again with every row."""
        for _, path in self.files():
            path.unlink(missing_ok=True)
        if self.dir.exists() and not any(self.dir.iterdir()):
            self.dir.rmdir()
        self.written, self.marks = [], None


CHECKPOINT_FIELDS = ("frames", "episodes", "updates", "rows", "wall_time", "torch_rng", "actor")


def has_checkpoint(ckpt_dir: Path) -> bool:
    """Whether ``ckpt_dir`` holds ``last.pt`` or ``prev.pt`` (readable or not)."""
    return any((Path(ckpt_dir) / n).exists() for n in ("last.pt", "prev.pt"))


def read_checkpoint(ckpt_dir: Path, doing: str = "resuming from") -> tuple[dict, Path]:
    """``last.pt``, or the previous checkpoint ``prev.pt`` when ``last.pt`` is unusable.

    Says in one line which file was unusable and which one is used; raises
    ``CheckpointError`` when neither can be read.
    """
    ckpt_dir = Path(ckpt_dir)
    problems = []
    for name in ("last.pt", "prev.pt"):
        path = ckpt_dir / name
        if not path.exists():
            if name == "last.pt":
                problems.append(f"{path} is missing")
            continue
        try:
            sd = torch.load(path, weights_only=True, map_location="cpu")
            missing = [k for k in CHECKPOINT_FIELDS if k not in sd]
            if missing:
                raise ValueError(f"no {', '.join(missing)}")
        except Exception as e:  # noqa: BLE001 (truncated zip, garbage, a foreign pickle...)
            problems.append(f"{path} is corrupt ({reason(e)})")
            continue
        if problems:
            warn(f"{problems[0]}; {doing} the previous checkpoint {path} "
                 f"({int(sd['frames'])} frames)")
        return sd, path
    if not has_checkpoint(ckpt_dir):
        raise CheckpointError(f"{ckpt_dir}: no checkpoint (last.pt or prev.pt)")
    raise CheckpointError("; ".join(problems) + "; no usable checkpoint is left")


def new_run_dir(cfg) -> Path:
    root = Path(cfg.run.root) / cfg.recipe
    rid = cfg.run.id or time.strftime("%Y%m%d-%H%M%S") + f"-s{cfg.seed}"
    path = root / rid
    k = 1
    while path.exists():
        path = root / f"{rid}-{k}"
        k += 1
    return path
