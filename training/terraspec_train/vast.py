"""`load-vast`: read the public VAST layout (Hanson et al., IROS 2022) into this package's format.

Layout: `data/NNNNNNN_img.jpg` and `data/NNNNNNN_spec.npy` share an index;
`calibration/dark_min.npy`, `calibration/light_max.npy`. Calibration as in VAST's own
loader: every second column (`[:, 1::2]`), drop readings whose mean <= 1800, keep bins
250..1800 (1550 bins), clamp light_max to >= 2000, reflectance = (x - dark) /
(light - dark + 1e-6) clamped to [0, 1]. Images are cut into 816 x 816 tiles that share
the sample's spectrum, resized to the model input. Classes come from a CSV of
`index,class` rows (VAST's per-sample labels). The output has the same splits and
manifest as `make-dataset`, so `fit --preset paper` and `evaluate` run on it directly.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from terraspec_train.data import manifest
from terraspec_train.data.generate import class_prototypes
from terraspec_train.data.splits import split_indices

BIN_LO, BIN_HI = 250, 1800  # kept spectrometer bins -> 1550
MIN_MEAN = 1800.0  # readings at or below this mean count are dark/invalid
LIGHT_FLOOR = 2000.0
TILE = 816  # px, VAST's image tiling
SPECTROMETER_NM = (350.0, 1100.0)  # StellarNet BlueWave range, used if no wavelength columns
VAST_CLASSES = ("asphalt", "brick", "carpet", "concrete", "grass", "gravel", "ice", "mulch",
                "sand", "tile", "turf")
#: The paper trained on these six and held the other five out as unseen.
PAPER_TRAINED = ("asphalt", "brick", "grass", "ice", "sand", "tile")
#: Friction per class: the RS-Net authors' lookup table (EF-Net config/friction.yaml) where
#: it has the class; otherwise the dry mid-range of docs/training.md's table (judgement).
VAST_FRICTION = {"asphalt": 0.74, "brick": 0.7, "carpet": 0.6, "concrete": 0.8, "grass": 0.3,
                 "gravel": 0.6, "ice": 0.1, "mulch": 0.525, "sand": 0.0, "tile": 0.7, "turf": 0.45}


def _columns(a: np.ndarray) -> np.ndarray:
    a = np.atleast_2d(np.asarray(a, dtype=np.float64))
    return a[:, 1::2][:, BIN_LO:BIN_HI]


def calibrate(spec: np.ndarray, dark: np.ndarray, light: np.ndarray) -> np.ndarray | None:
    """Mean calibrated reflectance [1550] of one sample's readings, or None if all invalid."""
    x = _columns(spec)
    x = x[x.mean(axis=1) > MIN_MEAN]
    if len(x) == 0:
        return None
    d = _columns(dark)[0]
    lt = np.maximum(_columns(light)[0], LIGHT_FLOOR)
    return np.clip((x - d) / (lt - d + 1e-6), 0.0, 1.0).mean(axis=0)


def wavelengths(spec: np.ndarray) -> list[float]:
    """Band centres (nm): the interleaved even columns if they hold wavelengths, else the
    spectrometer's range spread linearly over its bins."""
    a = np.atleast_2d(np.asarray(spec, dtype=np.float64))
    wl = a[0, 0::2][BIN_LO:BIN_HI]
    if np.all(np.diff(wl) > 0) and 300.0 < wl[0] and wl[-1] < 1200.0:
        return wl.tolist()
    n = a.shape[1] // 2
    return np.linspace(*SPECTROMETER_NM, n)[BIN_LO:BIN_HI].tolist()


def tiles(img: Image.Image, size: int) -> list[np.ndarray]:
    """Cut `img` into TILE x TILE tiles (at least one, centred) resized to size x size."""
    w, h = img.size
    ny, nx = max(1, h // TILE), max(1, w // TILE)
    t = min(TILE, w, h)
    oy, ox = (h - ny * t) // 2, (w - nx * t) // 2
    out = []
    for j in range(ny):
        for i in range(nx):
            box = (ox + i * t, oy + j * t, ox + (i + 1) * t, oy + (j + 1) * t)
            out.append(np.asarray(img.crop(box).resize((size, size), Image.Resampling.BILINEAR)))
    return out


def read_labels(path: Path) -> dict[str, str]:
    """index -> class from a CSV with `index,class` rows (a header row is allowed)."""
    with path.open() as fh:
        return {r[0].strip(): r[1].strip() for r in csv.reader(fh) if r and r[0].strip().isdigit()}


def _read_samples(root: Path, labels: Path, size: int) -> tuple[list[tuple[str, np.ndarray, list]], list[float], int]:
    """(class, spectrum, tiles) per usable sample, the wavelengths, and the skipped count."""
    dark = np.load(root / "calibration" / "dark_min.npy")
    light = np.load(root / "calibration" / "light_max.npy")
    lab = read_labels(labels)
    samples, wl, skipped = [], None, 0
    for img_path in tqdm(sorted((root / "data").glob("*_img.jpg")), desc="load-vast", unit="sample"):
        idx = img_path.name.split("_")[0]
        raw = np.load(root / "data" / f"{idx}_spec.npy")
        s = calibrate(raw, dark, light) if lab.get(idx) in VAST_CLASSES else None
        if s is None:
            skipped += 1
            continue
        wl = wl or wavelengths(raw)
        samples.append((lab[idx], s.astype(np.float32), tiles(Image.open(img_path).convert("RGB"), size)))
    if not samples:
        raise RuntimeError(f"{root}: no usable VAST samples")
    return samples, wl, skipped


def _arrays(samples: list, classes: list[str]) -> dict[str, np.ndarray]:
    rgb = [t for _, _, ts in samples for t in ts]
    n = len(rgb)
    return {"rgb": np.stack(rgb),
            "spectrum": np.stack([s for _, s, ts in samples for _ in ts]),
            "label": np.asarray([classes.index(c) for c, _, ts in samples for _ in ts], np.int16),
            "condition": np.zeros(n, np.int8),
            "friction": np.asarray([VAST_FRICTION[c] for c, _, ts in samples for _ in ts], np.float32)}


def load_vast(root: Path, labels: Path, out: Path, size: int, trained: list[str], seed: int = 0) -> dict:
    """Convert a VAST tree into train/val/test (per sample, so tiles of one spectrum stay
    together) and unseen (classes not in `trained`) splits plus a manifest."""
    samples, wl, skipped = _read_samples(root, labels, size)
    unseen = [c for c in VAST_CLASSES if c not in trained]
    seen = [s for s in samples if s[0] in trained]
    parts = split_indices(len(seen), np.random.default_rng([seed, 2]))
    out.mkdir(parents=True, exist_ok=True)
    sizes = {}
    groups = {**{k: ([seen[i] for i in v], trained) for k, v in parts.items()},
              "unseen": ([s for s in samples if s[0] in unseen], unseen)}
    protos = None
    for split, (members, names) in groups.items():
        if not members:
            raise RuntimeError(f"load-vast: split {split} is empty; need more samples")
        arrays = _arrays(members, names)
        np.savez(out / f"{split}.npz", **arrays)
        sizes[split] = len(arrays["label"])
        if split == "train":
            protos = class_prototypes(arrays, len(trained))
    m = {"generator_version": "vast", "seed": seed, "sizes": sizes, "wavelengths_nm": wl,
         "classes": list(trained), "unseen_classes": unseen, "conditions": ["dry"],
         "input_hw": [size, size], "source": str(root), "bins": [BIN_LO, BIN_HI],
         "samples": len(samples), "skipped_samples": skipped, "class_prototypes": np.nan_to_num(protos).tolist(),
         "hash": manifest.dataset_hash(out, list(sizes))}
    manifest.write_manifest(out, m)
    print(f"load-vast: {len(samples)} samples ({sum(sizes.values())} tiles), {skipped} skipped -> {out}")
    return m
