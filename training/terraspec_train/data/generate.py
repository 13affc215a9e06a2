"""`make-dataset`: render every split to .npz plus a manifest."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from terraspec_train.data import camera, manifest, splits, texture
from terraspec_train.data.conditions import CONDITIONS
from terraspec_train.data.patches import make_patch
from terraspec_train.data.spectra import TRAINED_CLASSES, UNSEEN_CLASSES, WAVELENGTHS_NM, load_library

INPUT_SIZE = 48  # px per 0.25 m cell (the `cell` preset's input)
#: Patches per split for the default dataset (per class they are balanced).
DEFAULT_SIZES = {"train": 24000, "val": 1600, "test": 2400, "unseen": 1200}


def _split_classes(split: str) -> list[str]:
    return list(UNSEEN_CLASSES) if split == "unseen" else list(TRAINED_CLASSES)


def render_split(split: str, n: int, pools: dict[str, np.ndarray], seed: int, size: int) -> dict[str, np.ndarray]:
    """Render `n` patches of one split; patch i depends only on (seed, split, i)."""
    classes = _split_classes(split)
    sid = splits.SPLITS.index(split)
    rgb = np.empty((n, size, size, 3), np.uint8)
    spec = np.empty((n, WAVELENGTHS_NM.size), np.float32)
    label, cond = np.empty(n, np.int16), np.empty(n, np.int8)
    fric, rough, sev = (np.empty(n, np.float32) for _ in range(3))
    for i in tqdm(range(n), desc=f"render {split}", unit="patch", leave=False):
        ci, ki = i % len(classes), (i // len(classes)) % len(CONDITIONS)
        p = make_patch(classes[ci], CONDITIONS[ki], pools, np.random.default_rng([seed, sid, i]), size)
        rgb[i], spec[i], label[i], cond[i] = p.rgb, p.spectrum, ci, ki
        fric[i], rough[i], sev[i] = p.friction, p.roughness, p.severity
    return {"rgb": rgb, "spectrum": spec, "label": label, "condition": cond,
            "friction": fric, "roughness": rough, "severity": sev}


def class_prototypes(train: dict[str, np.ndarray], n_classes: int) -> np.ndarray:
    """Mean training spectrum per class [C, B] (all conditions), for novelty detection."""
    return np.stack([train["spectrum"][train["label"] == c].mean(0) for c in range(n_classes)])


def make_dataset(out: Path, seed: int, sizes: dict[str, int], size: int = INPUT_SIZE) -> dict:
    """Generate all splits into `out` (train.npz, ..., manifest.json); returns the manifest."""
    t0 = time.time()
    out.mkdir(parents=True, exist_ok=True)
    lib = load_library(seed)
    pools, names = splits.split_pools(lib, seed)
    protos = None
    for split, n in sizes.items():
        arrays = render_split(split, n, pools[split], seed, size)
        np.savez(out / f"{split}.npz", **arrays)
        if split == "train":
            protos = class_prototypes(arrays, len(TRAINED_CLASSES))
    if protos is None:
        raise ValueError("sizes must include a train split")
    m = {
        "generator_version": manifest.GENERATOR_VERSION, "seed": seed, "sizes": sizes,
        "wavelengths_nm": WAVELENGTHS_NM.tolist(), "band_grid": "400-1000 nm, 10 nm steps (61 bands)",
        "classes": list(TRAINED_CLASSES), "unseen_classes": list(UNSEEN_CLASSES),
        "conditions": list(CONDITIONS), "input_hw": [size, size], "px_per_m": texture.PX_PER_M,
        "camera": camera.CAMERA, "spectra": names,
        "class_prototypes": protos.tolist(),
        "hash": manifest.dataset_hash(out, list(sizes)),
    }
    manifest.write_manifest(out, m)
    total = sum(sizes.values())
    print(f"make-dataset: {total} patches in {time.time() - t0:.0f} s -> {out} (hash {m['hash'][:12]})")
    return m


def ensure_dataset(root: Path, seed: int, sizes: dict[str, int]) -> dict:
    """Return root's manifest, generating the dataset first if it is absent."""
    if (root / manifest.MANIFEST_NAME).exists():
        return manifest.read_manifest(root)
    return make_dataset(root, seed, sizes)


def load_split(root: Path, split: str) -> dict[str, np.ndarray]:
    """Load one split's arrays."""
    with np.load(root / f"{split}.npz") as z:
        return {k: z[k] for k in z.files}
