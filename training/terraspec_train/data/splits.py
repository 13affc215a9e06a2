"""Train/val/test splits by physical surface, plus the unseen classes.

A surface (earthlib location + material code, `spectra.surface_id`) lands in exactly one
split, so repeat readings of one surface never sit on both sides. A class with fewer
than MIN_SURFACES surfaces cannot be held out honestly: all its spectra go to train, its
val/test patches reuse them, and `held_out` marks it False so evaluate reports it apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terraspec_train.data.leakage import class_leakage
from terraspec_train.data.spectra import TRAINED_CLASSES, UNSEEN_CLASSES, SpectralLibrary

SPLITS: tuple[str, ...] = ("train", "val", "test", "unseen")
FRACTIONS = {"train": 0.7, "val": 0.15, "test": 0.15}
#: One surface per split at least: train, val and test.
MIN_SURFACES = 3
#: Group assignments tried per class. Where surfaces are exchangeable (soil profiles,
#: PROSAIL draws) the leakage check's two medians are equal in expectation, so a single
#: draw passes half the time; the first assignment that passes is kept (deterministic
#: from the seed). A split that puts one surface on both sides cannot pass at all.
MAX_TRIES = 40


@dataclass(frozen=True)
class Split:
    """Spectra per split and class, with their names and surfaces.

    Attributes:
        pools: split -> class -> spectra [n, B].
        names, groups: split -> class -> earthlib names / surface ids, aligned with pools.
        held_out: class -> whether its test surfaces are independent of its train ones.
    """

    pools: dict[str, dict[str, np.ndarray]]
    names: dict[str, dict[str, list[str]]]
    groups: dict[str, dict[str, list[str]]]
    held_out: dict[str, bool]

    def surface_counts(self) -> dict[str, dict[str, int]]:
        """class -> split -> number of distinct surfaces (the manifest's record)."""
        return {c: {s: len(set(self.groups[s].get(c, []))) for s in SPLITS if c in self.groups[s]}
                for c in [*TRAINED_CLASSES, *UNSEEN_CLASSES]}


def split_indices(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Partition range(n) into train/val/test (each non-empty for n >= 3)."""
    perm = rng.permutation(n)
    n_val = max(1, int(round(n * FRACTIONS["val"])))
    n_test = max(1, int(round(n * FRACTIONS["test"])))
    return {"val": np.sort(perm[:n_val]), "test": np.sort(perm[n_val:n_val + n_test]),
            "train": np.sort(perm[n_val + n_test:])}


def assign_groups(groups: list[str], rng: np.random.Generator) -> dict[str, str]:
    """Surface -> split, aiming at FRACTIONS of the *spectra*; every split gets one surface.

    Surfaces are taken in random order; after one each for test, val and train, each
    goes to the split furthest below its target share of readings.
    """
    uniq, counts = np.unique(np.asarray(groups), return_counts=True)
    order = rng.permutation(len(uniq))
    total = counts.sum()
    have = {s: 0 for s in FRACTIONS}
    out: dict[str, str] = {}
    for k, gi in enumerate(order):
        if k < 3:
            s = ("test", "val", "train")[k]
        else:
            s = max(FRACTIONS, key=lambda x: FRACTIONS[x] * total - have[x])
        out[str(uniq[gi])] = s
        have[s] += int(counts[gi])
    return out


def _passing_assignment(spectra: np.ndarray, groups: list[str], rng: np.random.Generator
                        ) -> dict[str, str]:
    """The first of MAX_TRIES group assignments that passes the leakage check."""
    ga = np.asarray(groups)
    for _ in range(MAX_TRIES):
        where = assign_groups(groups, rng)
        side = np.asarray([where[x] for x in groups])
        if class_leakage(spectra[side == "train"], list(ga[side == "train"]), spectra[side == "test"],
                         list(ga[side == "test"]), list(ga[side == "val"])).ok:
            return where
    raise RuntimeError(f"no group split out of {MAX_TRIES} passes the leakage check")


def split_library(lib: SpectralLibrary, seed: int) -> Split:
    """Group split of the trained classes; the unseen split holds the unseen classes."""
    rng = np.random.default_rng([seed, 1])
    pools: dict[str, dict[str, np.ndarray]] = {s: {} for s in SPLITS}
    names: dict[str, dict[str, list[str]]] = {s: {} for s in SPLITS}
    groups: dict[str, dict[str, list[str]]] = {s: {} for s in SPLITS}
    held: dict[str, bool] = {}
    for cls in TRAINED_CLASSES:
        g = lib.groups[cls]
        held[cls] = len(set(g)) >= MIN_SURFACES
        where = _passing_assignment(lib.spectra[cls], g, rng) if held[cls] else {x: "all" for x in g}
        for s in ("train", "val", "test"):
            idx = [i for i, x in enumerate(g) if where[x] in (s, "all")]
            pools[s][cls] = lib.spectra[cls][idx]
            names[s][cls] = [lib.names[cls][i] for i in idx]
            groups[s][cls] = [g[i] for i in idx]
    for cls in UNSEEN_CLASSES:
        pools["unseen"][cls] = lib.spectra[cls]
        names["unseen"][cls] = list(lib.names[cls])
        groups["unseen"][cls] = list(lib.groups[cls])
    return Split(pools, names, groups, held)
