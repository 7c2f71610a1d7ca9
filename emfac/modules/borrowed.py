"""A module that one part reads and another owns.

EMFAC's representation modules (E_a, D_s, f_att, D_R) are trained by their learner's own
loss and read by the critic's input builder. TorchRL's losses make the critic functional:
every parameter registered under it is copied into the critic's (and the target critic's)
parameters and optimised with them. So the builder holds the modules as :class:`Borrowed`:
not a submodule (none of their parameters or state-dict entries are the builder's), and
shared, not copied, when the network is deep-copied (a target network reads the same
modules). Their owner, the EMFAC learner, registers, saves, moves and optimises them.

>>> import copy
>>> from torch import nn
>>> encoder = nn.Linear(2, 2)
>>> reader = nn.Module()
>>> reader.encoder = Borrowed(encoder)
>>> list(reader.parameters()), copy.deepcopy(reader).encoder.module is encoder
([], True)
"""
from __future__ import annotations

from typing import Generic, TypeVar

T = TypeVar("T")


class Borrowed(Generic[T]):
    """``module``, held by reference: not registered on the holder, not copied by deepcopy."""

    __slots__ = ("module",)

    def __init__(self, module: T):
        self.module = module

    def __deepcopy__(self, memo) -> Borrowed[T]:
        return self

    def __repr__(self) -> str:
        return f"Borrowed({type(self.module).__name__})"


__all__ = ["Borrowed"]
