"""f_att's scorer over every ordered pair of agents, as fused kernels (``torch.compile``).

The scorer of :class:`~emfac.modules.attention.AgentAttention` with one hidden layer is

    score_ik = w_out . relu(u_i + W x_ik) + b_out,

with ``x_ik`` agent k's block in agent i's observation (width w = 3), ``u_i`` the own
features' part of the first layer (computed once per agent) and W ``(H, w)``. At 50 per side a
minibatch holds 256 x 50 x 49 = 627 200 pairs, so the hidden layer ``(pairs, H)`` is 80 MB per
pass, and the eager update spends most of its time writing and reading it through matrix
products of degenerate shapes (K = 3 in, N = 1 out) and ReLU's backward (docs/performance.md).

Here the forward pass and each gradient are separate fused loops that recompute the hidden
layer from ``x`` and ``u`` in registers and never store it: the forward pass, the gradient to
``u`` (a sum over k), to ``w_out`` and to each column of W (sums over every pair). One kernel a
reduction: inductor's kernels that fuse two reductions were several times slower here. The
arithmetic is the eager scorer's, summed in another order: equal to within float32 rounding
(tests/test_pair_kernels.py).

Compiling needs a C++ compiler (inductor's CPU backend) and takes some seconds on the first
call of each shape family; the compiled code is cached on disk for later processes.

>>> blocks, own = torch.rand(2, 3, 2, 3), torch.rand(2, 3, 8)
>>> w_block, w_out, b_out = torch.rand(8, 3), torch.rand(8), torch.rand(1)
>>> eager = (torch.relu(own.unsqueeze(-2) + blocks @ w_block.T) * w_out).sum(-1) + b_out
>>> torch.allclose(pair_scores(blocks, own, w_block, w_out, b_out), eager, atol=1e-6)
True
"""
from __future__ import annotations

import functools
import os
import shutil

import torch
from torch.utils._python_dispatch import _get_current_dispatch_mode


def compiler_available() -> bool:
    """Whether inductor's CPU backend finds a C++ compiler (``$CXX``, g++, c++ or clang++)."""
    names = [os.environ.get("CXX"), "g++", "c++", "clang++"]
    return any(shutil.which(n) for n in names if n)


def _hidden(blocks, own, w_block):
    """u_i + W x_ik ``(*B, n, k, H)``, as w broadcast products (a pointwise loop, fusable)."""
    h = own.unsqueeze(-2)
    for c in range(blocks.shape[-1]):
        h = h + blocks[..., c:c + 1] * w_block[:, c]
    return h


def _scores(blocks, own, w_block, w_out, b_out):
    return (torch.relu(_hidden(blocks, own, w_block)) * w_out).sum(-1) + b_out


def _pre_relu_grad(blocks, own, w_block, w_out, g):
    """d score / d h, times the upstream gradient ``g``: ``(*B, n, k, H)`` (never stored)."""
    return g.unsqueeze(-1) * w_out * (_hidden(blocks, own, w_block) > 0)


def _grad_own(blocks, own, w_block, w_out, g):
    return _pre_relu_grad(blocks, own, w_block, w_out, g).sum(-2)


def _grad_w_block_column(blocks, own, w_block, w_out, g, c: int):
    m = _pre_relu_grad(blocks, own, w_block, w_out, g)
    return (m * blocks[..., c:c + 1]).sum(tuple(range(blocks.dim() - 1)))


def _grad_w_out(blocks, own, w_block, w_out, g):
    h = torch.relu(_hidden(blocks, own, w_block))
    return (g.unsqueeze(-1) * h).sum(tuple(range(blocks.dim() - 1)))


@functools.cache
def _kernel(name: str):
    """The compiled kernel ``name`` (compiled on first use). Its inputs always have one batch
    dimension (:func:`pair_scores` flattens the others), no ``requires_grad`` (:func:`_run`)
    and symbolic sizes, so one process that scores several team sizes and batches (a
    collector, the minibatch, a benchmark over n) reuses a few compilations instead of one
    per shape, which soon passed dynamo's recompile limit of 8."""
    return torch.compile(globals()[name], fullgraph=True, dynamic=True)


def _run(name: str, *args):
    """Kernel ``name`` on ``args`` with the tensors detached: the autograd graph is
    :class:`_PairScores`' own, and a ``requires_grad`` flag would be one more guard (one
    more compilation) for every shape."""
    return _kernel(name)(*(a.detach() if isinstance(a, torch.Tensor) else a for a in args))


class _PairScores(torch.autograd.Function):
    @staticmethod
    def forward(ctx, blocks, own, w_block, w_out, b_out):
        ctx.save_for_backward(blocks, own, w_block, w_out)
        return _run("_scores", blocks, own, w_block, w_out, b_out)

    @staticmethod
    def backward(ctx, g):
        blocks, own, w_block, w_out = ctx.saved_tensors
        g = g.contiguous()
        need = ctx.needs_input_grad
        args = (blocks, own, w_block, w_out, g)
        grad_blocks = grad_own = grad_w = grad_w_out = grad_b = None
        if need[0]:  # blocks from data never need one; a learnt observation would
            grad_blocks = _pre_relu_grad(*args) @ w_block
        if need[1]:
            grad_own = _run("_grad_own", *args)
        if need[2]:
            grad_w = torch.stack([_run("_grad_w_block_column", *args, c)
                                  for c in range(blocks.shape[-1])], -1)
        if need[3]:
            grad_w_out = _run("_grad_w_out", *args)
        if need[4]:
            grad_b = g.sum().reshape(1)
        return grad_blocks, grad_own, grad_w, grad_w_out, grad_b


def pair_scores(blocks: torch.Tensor, own: torch.Tensor, w_block: torch.Tensor,
                w_out: torch.Tensor, b_out: torch.Tensor) -> torch.Tensor:
    """``w_out . relu(own_i + w_block x_ik) + b_out`` for every pair, in float32.

    Args:
        blocks: ``(*B, n, k, w)`` the others' blocks (a strided view is fine).
        own: ``(*B, n, H)`` the own part of the first layer, its bias included.
        w_block: ``(H, w)``; w_out: ``(H,)``; b_out: ``(1,)``.

    Returns ``(*B, n, k)``. Inside an autocast region it still runs in float32 (it multiplies
    no matrices).
    """
    kind = blocks.device.type
    with torch.autocast(kind, enabled=False):
        args = [t.float() for t in (blocks, own, w_block, w_out, b_out)]
        if _get_current_dispatch_mode() is not None:
            # a Python dispatch mode (FlopCounterMode, a tracer) cannot enter compiled code:
            # the same scores in the eager form, whose matmuls the mode then sees
            blocks, own, w_block, w_out, b_out = args
            h = torch.relu(own.unsqueeze(-2) + blocks @ w_block.T)
            return h @ w_out + b_out
        blocks, own = args[0], args[1]
        batch = blocks.shape[:-3]
        flat = (blocks.reshape(-1, *blocks.shape[-3:]), own.reshape(-1, *own.shape[-2:]))
        return _PairScores.apply(*flat, *args[2:]).reshape(*batch, *blocks.shape[-3:-1])


__all__ = ["compiler_available", "pair_scores"]
