"""The arithmetic precision of the gradient update (``trainer.precision``).

``float32`` runs the update as it is written. ``bfloat16`` runs it inside
``torch.autocast(device, torch.bfloat16)``: the matrix products (``linear``, ``baddbmm``,
``matmul``) take bfloat16 inputs, while the master weights, the gradients, the optimiser state
and the losses stay float32 (autocast keeps ``mse_loss`` and ``huber_loss`` in float32, and
the optimiser never runs under it). The output layer of every network runs in float32 on a
float32 copy of its input (:class:`Float32Output`), so a Q-value, a TD target, an action and
an attention score keep float32's resolution: a Q-value near 30 would otherwise move in steps
of 0.125.

bfloat16 can pay only where the hardware multiplies it natively (a CPU with AVX512-BF16 or AMX,
a GPU with bfloat16 tensor cores); elsewhere torch emulates it and the update is many times
slower, so such a machine gets one line and runs float32. Native is not always faster: the
ratio of the bfloat16 to the float32 matmul rate depends on the chip, and
``benchmarks.scale_bench`` measures both peaks on the machine at hand (docs/performance.md).

>>> resolve_precision("float32", torch.device("cpu"))
torch.float32
>>> with update_precision(torch.float32, torch.device("cpu")):
...     torch.is_autocast_enabled("cpu")
False
"""
from __future__ import annotations

import contextlib
import sys

import torch
from torch import nn

from emfac.recipes import PRECISIONS, REPLAY_OBS_DTYPES

OBS_DTYPES = {name: getattr(torch, name) for name in REPLAY_OBS_DTYPES}
"""The torch dtype of each ``trainer.replay_obs_dtype``."""


def native_bfloat16(device: torch.device) -> bool:
    """Whether ``device`` multiplies bfloat16 in hardware (AVX512-BF16 or AMX on a CPU,
    bfloat16 support on a CUDA GPU)."""
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        cpu = torch.cpu
        return bool(getattr(cpu, "_is_avx512_bf16_supported", lambda: False)()
                    or getattr(cpu, "_is_amx_tile_supported", lambda: False)())
    return False


def resolve_precision(name: str, device: torch.device, say=None) -> torch.dtype:
    """The dtype the update runs in for ``trainer.precision=name`` on ``device``.

    A name outside :data:`PRECISIONS`, or a device where this torch build has no autocast,
    raises ValueError (the recipe check turns it into one line and exit code 2). bfloat16 on
    a device without native bfloat16 matmuls prints one line (through ``say``, stderr by
    default) and gives float32.
    """
    if name not in PRECISIONS:
        raise ValueError(f"trainer.precision must be one of {', '.join(PRECISIONS)}, "
                         f"got {name!r}")
    if name == "float32":
        return torch.float32
    if not torch.amp.is_autocast_available(device.type):
        raise ValueError(f"trainer.precision=bfloat16: this torch has no autocast on "
                         f"{device.type}; use trainer.precision=float32")
    if not native_bfloat16(device):
        (say or _stderr)(f"emfac: note: trainer.precision=bfloat16: this {device.type} has no "
                         f"native bfloat16 matmuls (AVX512-BF16, AMX or a bfloat16 GPU), where "
                         f"emulated bfloat16 is slower than float32; running float32")
        return torch.float32
    return torch.bfloat16


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


def update_precision(dtype: torch.dtype, device: torch.device):
    """The context one gradient update runs in: nothing for float32, autocast otherwise."""
    if dtype == torch.float32:
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=dtype)


def float32_under_autocast(fn, x: torch.Tensor, *args):
    """``fn(x, *args)``; inside an autocast region ``fn`` runs with autocast off on a float32
    ``x`` (the output layers' rule, module docstring)."""
    kind = x.device.type
    if torch.is_autocast_enabled(kind):
        with torch.autocast(kind, enabled=False):
            return fn(x.float(), *args)
    return fn(x, *args)


class Float32Output(nn.Linear):
    """``nn.Linear`` that stays float32 under autocast: a network's output layer.

    >>> layer = Float32Output(4, 1)
    >>> with torch.autocast("cpu", torch.bfloat16):
    ...     layer(torch.rand(3, 4)).dtype, nn.Linear(4, 1)(torch.rand(3, 4)).dtype
    (torch.float32, torch.bfloat16)
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return float32_under_autocast(super().forward, x)


__all__ = ["OBS_DTYPES", "PRECISIONS", "Float32Output", "float32_under_autocast", "native_bfloat16",
           "resolve_precision", "update_precision"]
