"""Train/val/test splits with no library spectrum in two splits, plus unseen classes."""

from __future__ import annotations

import numpy as np

from terraspec_train.data.spectra import TRAINED_CLASSES, UNSEEN_CLASSES, SpectralLibrary

SPLITS: tuple[str, ...] = ("train", "val", "test", "unseen")
FRACTIONS = {"train": 0.7, "val": 0.15, "test": 0.15}


def split_indices(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Partition range(n) into train/val/test (each non-empty for n >= 3)."""
    perm = rng.permutation(n)
    n_val = max(1, int(round(n * FRACTIONS["val"])))
    n_test = max(1, int(round(n * FRACTIONS["test"])))
    return {"val": np.sort(perm[:n_val]), "test": np.sort(perm[n_val:n_val + n_test]),
            "train": np.sort(perm[n_val + n_test:])}


def split_pools(lib: SpectralLibrary, seed: int) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, list[str]]]]:
    """Spectra pools per split and class, and the earthlib names in each.

    Trained classes are partitioned per class; the unseen split holds the unseen
    classes' spectra (all of them) and nothing else.
    """
    rng = np.random.default_rng([seed, 1])
    pools: dict[str, dict[str, np.ndarray]] = {s: {} for s in SPLITS}
    names: dict[str, dict[str, list[str]]] = {s: {} for s in SPLITS}
    for cls in TRAINED_CLASSES:
        # Split by earthlib name: a few names label several measurements; they stay together.
        unique = sorted(set(lib.names[cls]))
        for s, uidx in split_indices(len(unique), rng).items():
            keep = {unique[i] for i in uidx}
            idx = [i for i, n in enumerate(lib.names[cls]) if n in keep]
            pools[s][cls] = lib.spectra[cls][idx]
            names[s][cls] = [lib.names[cls][i] for i in idx]
    for cls in UNSEEN_CLASSES:
        pools["unseen"][cls] = lib.spectra[cls]
        names["unseen"][cls] = list(lib.names[cls])
    return pools, names
