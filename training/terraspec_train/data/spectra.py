"""Measured reflectance spectra from earthlib, grouped into terrain classes.

earthlib 1.1.0 ships 7,261 spectra (Santa Barbara urban library, ICRAF-ISRIC soils,
PROSAIL canopies, ...) as an ENVI spectral library, 400-2450 nm at 10 nm with gaps.
We keep the contiguous 10 nm grid over the spectrometer's useful range, 400-1000 nm
(61 bands), and map earthlib's LEVEL_3 labels onto terrain classes.
"""

from __future__ import annotations

import csv
import importlib.resources
from dataclasses import dataclass

import numpy as np

#: The band grid of every spectrum this package produces (nm): 400, 410, ..., 1000.
WAVELENGTHS_NM: np.ndarray = np.arange(400.0, 1001.0, 10.0)

#: Terrain classes the model is trained on, in model output order, with the earthlib
#: LEVEL_3 labels that feed each one.
TRAINED_CLASSES: dict[str, tuple[str, ...]] = {
    "asphalt": ("asphalt", "road", "parking_lot"),
    "concrete": ("sidewalk", "driveway", "concrete_tile"),
    "gravel": ("gravel",),
    "sand": ("sand",),
    "soil": ("soil", "dirt"),
    "grass": ("canopy",),
    "mulch": ("bark", "litter", "wood", "npv"),
    "tile": ("tile",),
}

#: Held-out classes never seen in training (the paper's unseen-class test).
UNSEEN_CLASSES: dict[str, tuple[str, ...]] = {
    "char": ("char",),
    "paint": ("paint",),
    "metal": ("metal", "manhole"),
}

#: Largest number of spectra kept per class. soil (4,194) and canopy (2,000) would
#: otherwise swamp the rest; 240 still gives every split well over 30 spectra.
MAX_SPECTRA_PER_CLASS = 240

_N_SAMPLES = 180  # bands per spectrum in earthlib's spectra.sli (see its .hdr)


@dataclass(frozen=True)
class SpectralLibrary:
    """Reflectance spectra per terrain class on the WAVELENGTHS_NM grid.

    Attributes:
        spectra: class name -> array [n_spectra, B] of reflectance in [0, 1].
        names: class name -> earthlib spectrum names, aligned with `spectra`.
    """

    spectra: dict[str, np.ndarray]
    names: dict[str, list[str]]

    def prototypes(self, classes: list[str]) -> np.ndarray:
        """Mean spectrum per class, [C, B], in the order of `classes`."""
        return np.stack([self.spectra[c].mean(axis=0) for c in classes])


def _read_raw() -> tuple[list[dict[str, str]], np.ndarray]:
    root = importlib.resources.files("earthlib") / "data"
    with (root / "spectra.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    raw = np.frombuffer((root / "spectra.sli").read_bytes(), dtype="<f4")
    if raw.size != len(rows) * _N_SAMPLES:
        raise RuntimeError(
            f"earthlib spectra.sli holds {raw.size} values, expected {len(rows)} x {_N_SAMPLES}"
        )
    return rows, raw.reshape(len(rows), _N_SAMPLES)


def load_library(seed: int = 0, max_per_class: int = MAX_SPECTRA_PER_CLASS) -> SpectralLibrary:
    """Load earthlib spectra for trained and unseen classes on the 400-1000 nm grid.

    Spectra with non-finite values or reflectance outside (0, 1] are dropped; large
    classes are subsampled to `max_per_class` with a generator seeded by `seed`.
    """
    rows, raw = _read_raw()
    bands = raw[:, : WAVELENGTHS_NM.size].astype(np.float64)
    rng = np.random.default_rng(seed)
    spectra: dict[str, np.ndarray] = {}
    names: dict[str, list[str]] = {}
    for cls, labels in {**TRAINED_CLASSES, **UNSEEN_CLASSES}.items():
        idx = [i for i, r in enumerate(rows) if r["LEVEL_3"] in labels]
        good = [i for i in idx if np.all(np.isfinite(bands[i])) and 0 < bands[i].max() <= 1.0]
        if len(good) > max_per_class:
            good = sorted(rng.choice(good, size=max_per_class, replace=False).tolist())
        if len(good) < 10:
            raise RuntimeError(f"class {cls}: only {len(good)} usable earthlib spectra")
        spectra[cls] = np.clip(bands[good], 0.0, 1.0)
        names[cls] = [rows[i]["NAME"] for i in good]
    return SpectralLibrary(spectra=spectra, names=names)
