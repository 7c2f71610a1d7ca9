"""Typed options of the parts, each default stated here once: the recipes' ``algo.emfac`` and
``algo.mean_field`` sections are made from these dataclasses (``emfac.recipes``), and a module
built without a recipe takes its defaults from here, never from a recipe file.

Plain Python, no torch: the recipe loader imports it without loading the networks.

>>> from emfac.options import EMFACOptions, merged_options
>>> EMFACOptions().attention_rate, merged_options(EMFACOptions, {"min_keep": 2})["min_keep"]
(0.3, 2)
>>> merged_options(EMFACOptions, {"atention_rate": 0.1})
Traceback (most recent call last):
KeyError: "unknown algo.emfac keys ['atention_rate']; known: ..."
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


@dataclass(frozen=True)
class EMFACOptions:
    """``algo.emfac``: EMFAC and its ablations (docs/emfac.md)."""

    high_action_dim: int = 4
    """the dimension of the high-level action a_hat (the paper: 4)"""
    attention_rate: float = 0.3
    """k, the share of the neighbours kept: floor(k (n-1)) of them, at least ``min_keep``
    (the paper: 0.3)"""
    min_keep: int = 1
    """keep at least this many neighbours when k > 0"""
    neighbour_radius: float | None = None
    """None: every other live defender; a distance: those within it"""
    divide_by_count: bool = False
    """true: ma_i = (1/N_i) sum_j w'_ij a_hat_j (the paper, literally)"""
    detach_mean_action: bool = True
    """ma_i gives no gradient to the neighbours' actors"""
    type_encoding: str = "onehot"
    """onehot | embedding"""
    encoder_hidden: list = field(default_factory=lambda: [128, 128])
    """E_a's hidden widths"""
    decoder_hidden: list = field(default_factory=lambda: [128, 128])
    """D_s's and D_R's hidden widths"""
    attention_hidden: list = field(default_factory=lambda: [32])
    """f_att's scorer, which runs on n (n-1) pairs per sample"""
    pair_kernels: str = "eager"
    """eager | fused: f_att's n (n-1) pairs in compiled kernels and the neighbours' means as
    one matrix product (the same sums in another order; needs a C++ compiler;
    docs/performance.md)"""
    decoder_own_action: bool = False
    """D_s also sees the own high-level action (not in the paper)"""
    critic_own_action: str = "raw"
    """the own action in the critic input: raw (a_i itself; the neighbours stay embedded) |
    high_level (a_hat_i, the paper; docs/learning.md)"""
    critic_mean_action: str = "embedded"
    """the neighbours in the critic input: embedded (sum_j w'_ij a_hat_j, the paper) | none
    (left out: attention on the state only)"""
    lr: float = 0.001
    """the representation optimiser's learning rate (Adam)"""
    freeze_after: int | None = 5000
    """representation updates before E_a and f_att freeze; None: never"""
    every: int = 1
    """one representation update every ``every`` RL updates"""
    huber_delta: float = 1.0
    """the representation losses' Huber threshold"""
    cache_frozen_attention: bool = True
    """once frozen, the replay stores f_att's top-k per frame"""


@dataclass(frozen=True)
class MeanFieldOptions:
    """``algo.mean_field``: MTMFAC and EMFAC w/o EMF (docs/algorithms.md)."""

    n_types: int = 16
    """perimeter_defense.dynamics.N_TYPES, the game's (checked when a module is built)"""
    detach_mean_action: bool = True
    """the mean action gives no gradient to the neighbours' actors"""
    neighbour_radius: float | None = None
    """None: every other live defender; a distance: those within it"""


SECTIONS = {"emfac": EMFACOptions, "mean_field": MeanFieldOptions}
"""The ``algo`` sections that these dataclasses make, by name."""


def defaults(options_cls) -> dict:
    """The defaults of ``options_cls`` as a plain dict, in field order (a new one each call)."""
    return dataclasses.asdict(options_cls())


def merged_options(options_cls, given: dict | None) -> dict:
    """The defaults of ``options_cls`` updated with ``given``; a key it does not declare
    raises KeyError naming it."""
    out = defaults(options_cls)
    given = dict(given or {})
    unknown = set(given) - set(out)
    if unknown:
        section = next(k for k, v in SECTIONS.items() if v is options_cls)
        raise KeyError(f"unknown algo.{section} keys {sorted(unknown)}; known: {sorted(out)}")
    out.update(given)
    return out


__all__ = ["SECTIONS", "EMFACOptions", "MeanFieldOptions", "defaults", "merged_options"]
