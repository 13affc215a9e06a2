"""Leakage check of a spectral split: is the test set as far from train as a new surface?

Two conditions per held-out class:
1. no surface (group) appears in two of train/val/test;
2. the median distance from a test spectrum to its nearest train spectrum is at least
   the median distance from a train spectrum to its nearest train spectrum of a
   *different* surface, i.e. a test spectrum is no closer to train than independent
   surfaces are to each other. Repeat readings of one surface split across train and
   test make (2) fail (their nearest train neighbour is a near copy).
Distance = mean squared difference over bands (the scale of spectral MSE).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

_CHUNK = 512  # rows per distance block (keeps memory ~ 512 x n_train floats)


@dataclass(frozen=True)
class ClassLeakage:
    """The check's figures for one class."""

    shared_groups: int
    test_to_train: float
    train_between_groups: float

    @property
    def ok(self) -> bool:
        """Both conditions hold."""
        return self.shared_groups == 0 and self.test_to_train >= self.train_between_groups


def _nearest(a: np.ndarray, b: np.ndarray, ga: np.ndarray | None = None,
             gb: np.ndarray | None = None) -> np.ndarray:
    """Per row of `a`, the smallest mean squared distance to a row of `b` (of another group
    when groups are given)."""
    out = np.empty(len(a))
    bb = (b**2).sum(1)
    for i in range(0, len(a), _CHUNK):
        x = a[i:i + _CHUNK]
        d = ((x**2).sum(1)[:, None] + bb[None] - 2 * x @ b.T) / a.shape[1]
        if ga is not None and gb is not None:
            d = np.where(ga[i:i + _CHUNK, None] == gb[None], np.inf, d)
        out[i:i + len(x)] = d.min(1)
    return np.maximum(out, 0.0)


def class_leakage(train: np.ndarray, train_groups: list[str], test: np.ndarray,
                  test_groups: list[str], val_groups: Sequence[str] = ()) -> ClassLeakage:
    """Leakage figures of one class's train/test spectra and surfaces."""
    tr, te, va = set(train_groups), set(test_groups), set(val_groups)
    shared = len(tr & te) + len(tr & va) + len(te & va)
    g = np.asarray(train_groups)
    return ClassLeakage(shared, float(np.median(_nearest(test, train))),
                        float(np.median(_nearest(train, train, g, g))))


def check_split(pools: dict[str, dict[str, np.ndarray]], groups: dict[str, dict[str, list[str]]],
                classes: list[str]) -> dict[str, ClassLeakage]:
    """Run the check for `classes` on a split's pools and surface ids."""
    return {c: class_leakage(pools["train"][c], groups["train"][c], pools["test"][c],
                             groups["test"][c], groups["val"][c]) for c in classes}
