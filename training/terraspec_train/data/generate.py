"""`make-dataset`: render every split to .npz plus a manifest.

Splits val/test/unseen are rendered by the training families in turn (patch i by family
i mod F), train by them and the camera-randomising family (AUGMENT_FAMILIES) in turn;
`demo` by the demo family alone, from test-split spectra and photos.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from terraspec_train.aliases import Json
from terraspec_train.data import leakage, manifest, splits, texture
from terraspec_train.data.conditions import CONDITIONS
from terraspec_train.data.families import (
    AUGMENT_FAMILIES,
    BY_NAME,
    DEMO_FAMILY,
    FAMILIES,
    TRAINING_FAMILIES,
    family_index,
)
from terraspec_train.data.patches import make_patch
from terraspec_train.data.spectra import TRAINED_CLASSES, UNSEEN_CLASSES, WAVELENGTHS_NM, SpectralLibrary, load_library

#: Splits make-dataset can render (the index seeds each split's patches).
RENDER_SPLITS: tuple[str, ...] = (*splits.SPLITS, "demo")

INPUT_SIZE = 48  # px per 0.25 m cell (the `cell` preset's input)
#: Patches per split for the default dataset, spread evenly over the split's families
#: (6,000 train patches per family, as in data v2, plus 6,000 camera-randomised ones; the
#: demo split is rendered by the demo family alone, from test-split spectra).
DEFAULT_SIZES = {"train": 24000, "val": 1200, "test": 2400, "unseen": 900, "demo": 480}
#: Per-patch camera metadata arrays (what a real camera reports; model v2's context).
CAMERA_KEYS = ("exposure_s", "analog_gain", "digital_gain", "wb_gains")


def _split_classes(split: str) -> list[str]:
    return list(UNSEEN_CLASSES) if split == "unseen" else list(TRAINED_CLASSES)


def split_families(split: str) -> list[str]:
    """Families that render a split: the demo family for `demo`, the training ones and the
    camera-randomising ones for `train`, the training ones otherwise."""
    if split == "demo":
        return [DEMO_FAMILY]
    return [*TRAINING_FAMILIES, *AUGMENT_FAMILIES] if split == "train" else list(TRAINING_FAMILIES)


def patch_plan(i: int, n_classes: int, n_families: int) -> tuple[int, int, int]:
    """(class, condition, family) of patch i: families interleave, then classes, then conditions."""
    j = i // n_families
    return j % n_classes, (j // n_classes) % len(CONDITIONS), i % n_families


def render_split(split: str, n: int, pools: dict[str, np.ndarray], seed: int, size: int) -> dict[str, np.ndarray]:
    """Render `n` patches of one split; patch i depends only on (seed, split, i)."""
    classes, fams = _split_classes(split), split_families(split)
    sid = RENDER_SPLITS.index(split)
    photo_split = "test" if split == "demo" else split
    rgb = np.empty((n, size, size, 3), np.uint8)
    spec = np.empty((n, WAVELENGTHS_NM.size), np.float32)
    label, cond, fam = np.empty(n, np.int16), np.empty(n, np.int8), np.empty(n, np.int8)
    fric, rough, sev, t, ag, dg, lux = (np.empty(n, np.float32) for _ in range(7))
    wb = np.empty((n, 3), np.float32)
    for i in tqdm(range(n), desc=f"render {split}", unit="patch", leave=False):
        ci, ki, fi = patch_plan(i, len(classes), len(fams))
        f = BY_NAME[fams[fi]]
        p = make_patch(classes[ci], CONDITIONS[ki], pools, f, photo_split, np.random.default_rng([seed, sid, i]), size)
        rgb[i], spec[i], label[i], cond[i], fam[i] = p.rgb, p.spectrum, ci, ki, family_index(f.name)
        fric[i], rough[i], sev[i], lux[i] = p.friction, p.roughness, p.severity, p.lux
        t[i], ag[i], dg[i], wb[i] = p.meta.exposure_s, p.meta.analog_gain, p.meta.digital_gain, p.meta.wb_gains
    return {"rgb": rgb, "spectrum": spec, "label": label, "condition": cond, "family": fam,
            "friction": fric, "roughness": rough, "severity": sev, "exposure_s": t, "analog_gain": ag,
            "digital_gain": dg, "wb_gains": wb, "lux": lux}


def class_prototypes(train: dict[str, np.ndarray], n_classes: int) -> np.ndarray:
    """Mean training spectrum per class [C, B] (all conditions), for novelty detection."""
    return np.stack([train["spectrum"][train["label"] == c].mean(0) for c in range(n_classes)])


def _leakage_record(sp: splits.Split) -> Json:
    held = [c for c in TRAINED_CLASSES if sp.held_out[c]]
    res = leakage.check_split(sp.pools, sp.groups, held)
    return {c: {"ok": r.ok, "shared_surfaces": r.shared_groups, "median_test_to_train": r.test_to_train,
                "median_train_between_surfaces": r.train_between_groups} for c, r in res.items()}


def _manifest(seed: int, sizes: dict[str, int], size: int, lib: SpectralLibrary, sp: splits.Split,
              protos: np.ndarray, out: Path) -> Json:
    return {
        "generator_version": manifest.GENERATOR_VERSION, "seed": seed, "sizes": sizes,
        "wavelengths_nm": WAVELENGTHS_NM.tolist(), "band_grid": "400-1000 nm, 10 nm steps (61 bands)",
        "classes": list(TRAINED_CLASSES), "unseen_classes": list(UNSEEN_CLASSES),
        "conditions": list(CONDITIONS), "input_hw": [size, size], "px_per_m": texture.PX_PER_M,
        "families": {f.name: f.describe() for f in FAMILIES}, "family_order": [f.name for f in FAMILIES],
        "training_families": list(TRAINING_FAMILIES), "augment_families": list(AUGMENT_FAMILIES),
        "demo_family": DEMO_FAMILY,
        "camera_metadata": list(CAMERA_KEYS), "photo_pools": {k: list(v) for k, v in texture.PHOTO_POOLS.items()},
        "spectra": sp.names, "surfaces": sp.surface_counts(), "held_out": sp.held_out,
        "simulated_spectra": {c: int(v.sum()) for c, v in lib.simulated.items()},
        "leakage": _leakage_record(sp), "class_prototypes": protos.tolist(),
        "hash": manifest.dataset_hash(out, list(sizes)),
    }


def make_dataset(out: Path, seed: int, sizes: dict[str, int], size: int = INPUT_SIZE) -> Json:
    """Generate all splits into `out` (train.npz, ..., manifest.json); returns the manifest."""
    t0 = time.time()
    out.mkdir(parents=True, exist_ok=True)
    lib = load_library()
    sp = splits.split_library(lib, seed)
    protos = None
    for split, n in sizes.items():
        pools = sp.pools["test" if split == "demo" else split]
        arrays = render_split(split, n, pools, seed, size)
        np.savez(out / f"{split}.npz", **arrays)  # type: ignore[arg-type]  # numpy stub: ** might fill allow_pickle
        if split == "train":
            protos = class_prototypes(arrays, len(TRAINED_CLASSES))
    if protos is None:
        raise ValueError("sizes must include a train split")
    m = _manifest(seed, sizes, size, lib, sp, protos, out)
    manifest.write_manifest(out, m)
    total = sum(sizes.values())
    print(f"make-dataset: {total} patches in {time.time() - t0:.0f} s -> {out} (hash {m['hash'][:12]})")
    return m


def select(arrays: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    """The rows of every array where `mask` holds."""
    return {k: v[mask] for k, v in arrays.items()}


def outside_families(family: np.ndarray, names: str) -> np.ndarray:
    """Mask of the rows whose render family (per-row `family` indices) is none of `names`
    (comma-separated; empty: every row)."""
    left_out = [family_index(n) for n in filter(None, (n.strip() for n in names.split(",")))]
    kept: np.ndarray = ~np.isin(family, left_out)
    return kept


def without_families(arrays: dict[str, np.ndarray], names: str) -> dict[str, np.ndarray]:
    """The rows of every array whose render family is none of `names` (comma-separated;
    empty: every row)."""
    return select(arrays, outside_families(arrays["family"], names))


def ensure_dataset(root: Path, seed: int, sizes: dict[str, int]) -> Json:
    """Return root's manifest, generating the dataset first if it is absent."""
    if (root / manifest.MANIFEST_NAME).exists():
        return manifest.read_manifest(root)
    return make_dataset(root, seed, sizes)


def load_split(root: Path, split: str) -> dict[str, np.ndarray]:
    """Load one split's arrays."""
    with np.load(root / f"{split}.npz") as z:
        return {k: z[k] for k in z.files}
