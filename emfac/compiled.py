"""The gradient update's two RL losses under ``torch.compile`` (``trainer.compile``).

``trainer.compile=<mode>`` wraps the critic loss and the actor loss of a learner's
:class:`emfac.losses.OffPolicyLoss` in ``torch.compile(fn, mode=<mode>)``: the forward through
the critic input, the target actor, the twin critics and the TD target, and through
AOTAutograd its backward, become one graph each (no graph break on torch 2.13 with
TensorDict 0.15, for the centralised, mean-field and EMFAC critic inputs;
``tests/test_compiled.py`` checks that, and that the compiled update equals the eager one).
With ``trainer.live_rows`` the loss reads a row count back and breaks its graph there. The
optimiser steps stay eager: Adam is fused already. On a GPU ``reduce-overhead`` replays each
graph as a CUDA graph, TorchRL's sota ``td3`` ``cudagraphs`` flag and LeanRL's
``CudaGraphModule`` in one mode. On this project's CPU the compiled losses
pay on small updates only (docs/performance.md, *Compiled losses*), so the default is eager
(null).

The first update of each shape compiles (tens of seconds on one CPU core; inductor caches
the code on disk for later processes), and so does the first after E_a and f_att freeze.

>>> import torch
>>> from emfac.compiled import check_compile
>>> check_compile(None, torch.device("cpu")) is None
True
>>> check_compile("fast", torch.device("cpu"))
Traceback (most recent call last):
ValueError: trainer.compile must be null or one of default, reduce-overhead, max-autotune, got 'fast'
"""
from __future__ import annotations

import dataclasses

import torch

from emfac.modules.pair_scores import compiler_available
from emfac.recipes import COMPILE_MODES


def check_compile(mode: str | None, device: torch.device) -> str | None:
    """``mode`` when this machine can compile the update on ``device``; a ValueError that
    names the override otherwise."""
    if mode is None:
        return None
    if mode not in COMPILE_MODES:
        raise ValueError(f"trainer.compile must be null or one of {', '.join(COMPILE_MODES)}, "
                         f"got {mode!r}")
    if device.type == "cpu" and not compiler_available():
        raise ValueError(f"trainer.compile={mode}: inductor's CPU backend needs a C++ compiler "
                         "and none was found ($CXX, g++, c++, clang++); install one (Debian: "
                         "apt-get install g++) or leave trainer.compile=null")
    return mode


def compiled_losses(loss, mode: str | None):
    """``loss`` (an :class:`emfac.losses.OffPolicyLoss`) with its ``value_loss`` and
    ``actor_loss`` compiled in ``mode``; ``loss`` itself for ``None``. The loss module, its
    parameters and its targets are the same objects, so optimisers, ``SoftUpdate`` and
    checkpoints see no difference."""
    if mode is None:
        return loss
    compile_ = lambda fn: None if fn is None else torch.compile(fn, mode=mode)
    return dataclasses.replace(loss, value_loss=compile_(loss.value_loss),
                               actor_loss=compile_(loss.actor_loss))


__all__ = ["check_compile", "compiled_losses"]
