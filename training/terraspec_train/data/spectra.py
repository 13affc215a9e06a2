"""Measured reflectance spectra from earthlib, grouped into terrain classes.

earthlib 1.1.0 ships 7,261 spectra (Santa Barbara urban library, ICRAF-ISRIC soils,
PROSAIL canopies, ...) as an ENVI spectral library, 400-2450 nm at 10 nm with gaps.
We keep the contiguous 10 nm grid over the spectrometer's useful range, 400-1000 nm
(61 bands), map earthlib's LEVEL_3 labels onto terrain classes and keep every spectrum
that fits one. Each spectrum carries its *surface* (group): repeat readings of one
physical surface share it, so splits can keep a surface on one side.
"""

from __future__ import annotations

import csv
import importlib.resources
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

#: The band grid of every spectrum this package produces (nm): 400, 410, ..., 1000.
WAVELENGTHS_NM: np.ndarray = np.arange(400.0, 1001.0, 10.0)

#: Terrain classes the model is trained on, in model output order, with the earthlib
#: LEVEL_3 labels that feed each one.
TRAINED_CLASSES: dict[str, tuple[str, ...]] = {
    "asphalt": ("asphalt", "road", "parking_lot"),
    "concrete": ("sidewalk", "driveway", "concrete_tile", "bridge"),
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

#: earthlib sources whose spectra are simulated, not measured (kept, but labelled).
SIMULATED_SOURCES = ("prosail",)

_N_SAMPLES = 180  # bands per spectrum in earthlib's spectra.sli (see its .hdr)
#: Santa Barbara urban library names: a 6-letter code (2 letters category, 2 letters
#: material, 2 letters age/colour/condition) and a reading number, e.g. `rbmeyg.002-`.
_SB_NAME = re.compile(r"^([a-z]{4})[a-z]{2}\.\d+-?$")


@dataclass(frozen=True)
class SpectralLibrary:
    """Reflectance spectra per terrain class on the WAVELENGTHS_NM grid.

    Attributes:
        spectra: class name -> array [n_spectra, B] of reflectance in [0, 1].
        names: class name -> earthlib spectrum names, aligned with `spectra`.
        groups: class name -> surface id per spectrum (see `surface_id`).
        simulated: class name -> bool per spectrum, True for model output (PROSAIL).
    """

    spectra: dict[str, np.ndarray]
    names: dict[str, list[str]]
    groups: dict[str, list[str]]
    simulated: dict[str, np.ndarray]

    def prototypes(self, classes: list[str]) -> np.ndarray:
        """Mean spectrum per class, [C, B], in the order of `classes`."""
        return np.stack([self.spectra[c].mean(axis=0) for c in classes])


def surface_id(row: dict[str, str]) -> str:
    """The physical surface an earthlib spectrum was read from.

    Santa Barbara (ASD urban) readings: location + the code's category and material
    letters (the last two letters grade age or colour of the same surface, e.g. tile
    `fttrmm`/`fttrme` at one address). ICRAF-ISRIC soils: location + profile prefix.
    Everything else (JFSP samples, SpecEvo plots, PROSAIL draws): the spectrum itself.
    """
    name, loc = row["NAME"], f"{row['LAT']},{row['LON']}"
    m = _SB_NAME.match(name)
    if row["SOURCE"] == "asd" and m:
        return f"asd|{loc}|{m.group(1)}"
    if row["SOURCE"].startswith("icraf"):
        return f"icraf|{loc}|{name.split('_')[0]}"
    return f"{row['SOURCE']}|{loc}|{name}"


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


def load_library() -> SpectralLibrary:
    """Load every usable earthlib spectrum of the trained and unseen classes, 400-1000 nm.

    Spectra with non-finite values or reflectance outside (0, 1] are dropped; nothing is
    subsampled (endmembers are drawn uniformly from a split's pool, so a large pool
    does not outweigh a small one).
    """
    rows, raw = _read_raw()
    bands = raw[:, : WAVELENGTHS_NM.size].astype(np.float64)
    lib: dict[str, dict[str, Any]] = {"spectra": {}, "names": {}, "groups": {}, "simulated": {}}
    for cls, labels in {**TRAINED_CLASSES, **UNSEEN_CLASSES}.items():
        idx = [i for i, r in enumerate(rows) if r["LEVEL_3"] in labels]
        good = [i for i in idx if np.all(np.isfinite(bands[i])) and 0 < bands[i].max() <= 1.0]
        if len(good) < 10:
            raise RuntimeError(f"class {cls}: only {len(good)} usable earthlib spectra")
        lib["spectra"][cls] = np.clip(bands[good], 0.0, 1.0)
        lib["names"][cls] = [rows[i]["NAME"] for i in good]
        lib["groups"][cls] = [surface_id(rows[i]) for i in good]
        lib["simulated"][cls] = np.array([rows[i]["SOURCE"] in SIMULATED_SOURCES for i in good])
    return SpectralLibrary(**lib)
