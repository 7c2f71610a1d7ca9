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
