"""What a run will hold in memory, checked before the replay is allocated.

A run's memory is dominated by its replay at capacity: at 100 per side one frame holds
132 kB of float32 observations, so the paper's 1e5 frames need about 14 GB. The trainer builds
its networks, then asks :func:`check_fits` whether the replay, filled, and the networks fit
in the memory that is free, before the replay's first write allocates its rings (TorchRL's
``LazyTensorStorage`` allocates on the first ``extend``). A run that would not fit stops with
one line that gives the bytes needed against those free and the overrides that make it fit.

>>> fmt_bytes(14_061_000_000)
'14.1 GB'
"""
from __future__ import annotations

import math
from pathlib import Path

import torch
from omegaconf import OmegaConf

from emfac.errors import RecipeError

# a run's memory beyond its replay and parameters: the update's activations, the games, the
# collector's batch and the Python process itself (about 0.5-1.5 GB at 50-100 per side,
# docs/performance.md)
HEADROOM = 2 * 1024**3


def fmt_bytes(n: float) -> str:
    return f"{n / 1e9:.1f} GB" if n >= 1e8 else f"{n / 1e6:.1f} MB"


def available_bytes(device: torch.device) -> int | None:
    """Memory free for a new allocation on ``device``, or None where it cannot be read.

    The CPU's is Linux's ``MemAvailable``; a CUDA device's, ``torch.cuda.mem_get_info``.
    """
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    if device.type == "cpu":
        try:
            for line in Path("/proc/meminfo").read_text().splitlines():
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
        except OSError:
            return None
    return None


def parameter_bytes(module: torch.nn.Module) -> int:
    """Weights, their gradients and Adam's two moments: four copies of every parameter."""
    return 4 * sum(p.numel() * p.element_size() for p in module.parameters())


def chunk_frames(cfg) -> int:
    """The most frames a checkpoint's chunk of the replay copies at once: the frames between
    two checkpoints (``checkpoint.every_frames``), the whole buffer when one chunk may hold
    it (``checkpoint.save_buffer=stop``, or no periodic checkpoint), none without chunks."""
    save = OmegaConf.select(cfg, "checkpoint.save_buffer", default=False)
    every = OmegaConf.select(cfg, "checkpoint.every_frames", default=0)
    if not save:
        return 0
    return int(every) if save is True and every else int(cfg.trainer.buffer_size)


def check_fits(cfg, replay_bytes: int, network_bytes: int, available: int | None) -> None:
    """RecipeError when the replay at capacity, the copy a checkpoint's chunk of it holds
    while it is written (:func:`chunk_frames`), the networks and :data:`HEADROOM` exceed
    ``available`` (None: not checked).

    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.create({"recipe": "emfac_100v100", "trainer": {"buffer_size": 100000,
    ...                         "replay_obs_dtype": "float32"}})
    >>> check_fits(cfg, 14 * 10**9, 10**8, 24 * 10**9)  # fits: nothing said
    >>> try:
    ...     check_fits(cfg, 14 * 10**9, 10**8, 12 * 10**9)
    ... except RecipeError as e:
    ...     print(str(e)[:60])
    recipe 'emfac_100v100': the replay of trainer.buffer_size=10
    """
    if available is None:
        return
    t = cfg.trainer
    per_frame = replay_bytes / int(t.buffer_size)
    chunked = chunk_frames(cfg)
    chunk = min(int(t.buffer_size), chunked) * per_frame
    needed = replay_bytes + chunk + network_bytes + HEADROOM
    if needed <= available:
        return
    room = (available - network_bytes - HEADROOM) / per_frame  # frames of replay and chunk
    frames = room - chunked if room >= 2 * chunked else room / 2
    fitting = max(0, math.floor(frames / 1000) * 1000)
    fixes = [f"trainer.buffer_size={fitting}"] if fitting > 0 else []
    if str(t.replay_obs_dtype) == "float32":
        fixes.append("trainer.replay_obs_dtype=float16 (about half the replay)")
    fix = (" or ".join(fixes) + " fits") if fixes else "no buffer size fits"
    raise RecipeError(
        f"recipe {cfg.recipe!r}: the replay of trainer.buffer_size={t.buffer_size} frames "
        f"({fmt_bytes(replay_bytes)}), its checkpoint chunk ({fmt_bytes(chunk)}), the "
        f"networks ({fmt_bytes(network_bytes)}) and "
        f"{fmt_bytes(HEADROOM)} for the rest need {fmt_bytes(needed)}; "
        f"{fmt_bytes(available)} is free; {fix}")


__all__ = ["HEADROOM", "available_bytes", "check_fits", "chunk_frames", "fmt_bytes",
           "parameter_bytes"]
