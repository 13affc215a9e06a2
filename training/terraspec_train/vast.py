"""`load-vast`: read the public VAST layout (Hanson et al., IROS 2022) as its authors do.

Layout: `data/NNNNNNN_img.jpg` and `data/NNNNNNN_spec.npy` share an index;
`calibration/dark_min.npy` and `calibration/light_max.npy`. A spectrum file holds
readings x (wavelength, count) pairs interleaved; the calibration files are plain count
vectors, one value per spectrometer pixel. Calibration as in the authors' loaders (VAST
`transform_spec` / `SpectralData`, EF-Net `VastDataLoader`):

1. keep the spectrum's odd columns (`[:, 1::2]`, the counts);
2. drop readings whose mean over *all* those counts is <= 1800 (dark frames);
3. keep bins 250..1800 (1550 bins);
4. calibration vectors are used as they are: `light_max` clamped to >= 2000, both
   sliced `[250:1800]` (no odd-column step);
5. reflectance = (x - dark) / (light - dark + 1e-6), clamped to [0, 1].

A sample's spectrum is the mean over its valid readings (one image, one spectrum).
Images: the EF-Net RS-Net loader resizes the whole image to the model input (`paper`
preset: 224 px, normalised with mean = std = 0.5 in the graph); VAST's classifier code
cuts 816 x 816 tiles instead (`tile=True`). Friction: the authors' lookup table; its 0.0
entries are "no-go" placeholders, so those classes get NaN friction (no target) and stay
in classification. Splits are by *sequence* (a run of consecutive indices of one class):
consecutive frames are near copies, so a random frame split leaks.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from terraspec_train.aliases import Json
from terraspec_train.data import manifest
from terraspec_train.data.generate import class_prototypes
from terraspec_train.data.splits import split_indices

BIN_LO, BIN_HI = 250, 1800  # kept spectrometer bins -> 1550
MIN_MEAN = 1800.0  # readings at or below this mean count (over all bins) are dark/invalid
LIGHT_FLOOR = 2000.0
TILE = 816  # px, VAST's classifier tiling
SPECTROMETER_NM = (350.0, 1100.0)  # StellarNet BlueWave range, used if no wavelength columns
VAST_CLASSES = ("asphalt", "brick", "carpet", "concrete", "grass", "gravel", "ice", "mulch",
                "sand", "tile", "turf")
#: The paper trained on these six and held the other five out as unseen.
PAPER_TRAINED = ("asphalt", "brick", "grass", "ice", "sand", "tile")
#: The authors' friction lookup (EF-Net config/friction.yaml): grass reads their "foliage".
AUTHORS_FRICTION = {"asphalt": 0.74, "brick": 0.7, "carpet": 0.3, "concrete": 0.8, "grass": 0.3,
                    "ice": 0.1, "sand": 0.0, "tile": 0.7}
#: Classes the authors' table marks 0.0: no-go placeholders, not friction values.
NO_GO = tuple(c for c, v in AUTHORS_FRICTION.items() if v == 0.0)
#: VAST classes missing from the authors' table: this project's dry mid-range
#: (docs/training.md, judgement), flagged as such in the manifest.
JUDGEMENT_FRICTION = {"gravel": 0.6, "mulch": 0.525, "turf": 0.45}


def friction_of(cls: str) -> float:
    """Friction target of a VAST class: NaN for no-go classes."""
    if cls in NO_GO:
        return float("nan")
    return AUTHORS_FRICTION.get(cls, JUDGEMENT_FRICTION.get(cls, float("nan")))


def _vector(a: np.ndarray, n_bins: int, name: str) -> np.ndarray:
    v = np.asarray(a, dtype=np.float64).ravel()
    if v.size != n_bins:
        raise ValueError(f"{name} has {v.size} values; the spectra have {n_bins} count columns "
                         "(VAST's calibration files are plain count vectors, one per bin)")
    return v


def calibrate(spec: np.ndarray, dark: np.ndarray, light: np.ndarray) -> np.ndarray | None:
    """Mean calibrated reflectance [1550] of one sample's readings, or None if all are dark."""
    x = np.atleast_2d(np.asarray(spec, dtype=np.float64))[:, 1::2]
    x = x[x.mean(axis=1) > MIN_MEAN]
    if len(x) == 0:
        return None
    d = _vector(dark, x.shape[1], "dark_min")[BIN_LO:BIN_HI]
    lt = np.maximum(_vector(light, x.shape[1], "light_max"), LIGHT_FLOOR)[BIN_LO:BIN_HI]
    refl: np.ndarray = np.clip((x[:, BIN_LO:BIN_HI] - d) / (lt - d + 1e-6), 0.0, 1.0).mean(axis=0)
    return refl


def wavelengths(spec: np.ndarray) -> list[float]:
    """Band centres (nm): the interleaved even columns if they hold wavelengths, else the
    spectrometer's range spread linearly over its bins."""
    a = np.atleast_2d(np.asarray(spec, dtype=np.float64))
    wl = a[0, 0::2][BIN_LO:BIN_HI]
    if np.all(np.diff(wl) > 0) and 300.0 < wl[0] and wl[-1] < 1200.0:
        centres: list[float] = wl.tolist()
        return centres
    n = a.shape[1] // 2
    spread: list[float] = np.linspace(*SPECTROMETER_NM, n)[BIN_LO:BIN_HI].tolist()
    return spread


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


def whole(img: Image.Image, size: int) -> list[np.ndarray]:
    """The whole image resized to size x size (the EF-Net RS-Net loader)."""
    return [np.asarray(img.resize((size, size), Image.Resampling.BILINEAR))]


def read_labels(path: Path) -> dict[str, str]:
    """index -> class from a CSV with `index,class` rows (a header row is allowed)."""
    with path.open() as fh:
        return {r[0].strip(): r[1].strip() for r in csv.reader(fh) if r and r[0].strip().isdigit()}


def sequences(indices: list[int], labels: list[str]) -> list[int]:
    """Sequence id per sample: a new sequence starts where the index jumps or the class changes."""
    seq, out = -1, []
    for k, (i, c) in enumerate(zip(indices, labels, strict=True)):
        if k == 0 or i != indices[k - 1] + 1 or c != labels[k - 1]:
            seq += 1
        out.append(seq)
    return out


def _read_samples(root: Path, labels: Path, size: int, tile: bool) -> tuple[list[Json], list[float], int]:
    """Usable samples (index, class, spectrum, images), the wavelengths, and the skipped count."""
    dark = np.load(root / "calibration" / "dark_min.npy")
    light = np.load(root / "calibration" / "light_max.npy")
    lab = read_labels(labels)
    samples: list[Json] = []
    wl: list[float] | None = None
    skipped = 0
    for img_path in tqdm(sorted((root / "data").glob("*_img.jpg")), desc="load-vast", unit="sample"):
        idx = img_path.name.split("_")[0]
        raw = np.load(root / "data" / f"{idx}_spec.npy")
        s = calibrate(raw, dark, light) if lab.get(idx) in VAST_CLASSES else None
        if s is None:
            skipped += 1
            continue
        wl = wl or wavelengths(raw)
        img = Image.open(img_path).convert("RGB")
        samples.append({"index": int(idx), "class": lab[idx], "spectrum": s.astype(np.float32),
                        "images": tiles(img, size) if tile else whole(img, size)})
    if not samples:
        raise RuntimeError(f"{root}: no usable VAST samples")
    assert wl is not None  # set with the first sample
    seq = sequences([s["index"] for s in samples], [s["class"] for s in samples])
    for sample, q in zip(samples, seq, strict=True):
        sample["sequence"] = q
    return samples, wl, skipped


def _arrays(samples: list[Json], classes: list[str]) -> dict[str, np.ndarray]:
    rep = [(s, im) for s in samples for im in s["images"]]
    return {"rgb": np.stack([im for _, im in rep]),
            "spectrum": np.stack([s["spectrum"] for s, _ in rep]),
            "label": np.asarray([classes.index(s["class"]) for s, _ in rep], np.int16),
            "condition": np.zeros(len(rep), np.int8),
            "friction": np.asarray([friction_of(s["class"]) for s, _ in rep], np.float32),
            "sequence": np.asarray([s["sequence"] for s, _ in rep], np.int32)}


def split_sequences(samples: list[Json], trained: list[str], seed: int) -> dict[str, list[Json]]:
    """train/val/test by sequence, per class (a class with < 3 sequences goes to train)."""
    rng = np.random.default_rng([seed, 2])
    parts: dict[str, list[Json]] = {"train": [], "val": [], "test": []}
    for c in trained:
        mine = [s for s in samples if s["class"] == c]
        seqs = sorted({s["sequence"] for s in mine})
        if len(seqs) < 3:
            parts["train"] += mine
            continue
        for split, ix in split_indices(len(seqs), rng).items():
            keep = {seqs[i] for i in ix}
            parts[split] += [s for s in mine if s["sequence"] in keep]
    return parts


def load_vast(root: Path, labels: Path, out: Path, size: int, trained: list[str], seed: int = 0,
              tile: bool = False) -> Json:
    """Convert a VAST tree into train/val/test (by sequence) and unseen (classes not in
    `trained`) splits plus a manifest."""
    samples, wl, skipped = _read_samples(root, labels, size, tile)
    unseen = [c for c in VAST_CLASSES if c not in trained]
    groups = {**{k: (v, trained) for k, v in split_sequences(samples, trained, seed).items()},
              "unseen": ([s for s in samples if s["class"] in unseen], unseen)}
    out.mkdir(parents=True, exist_ok=True)
    sizes, protos = {}, None
    for split, (members, names) in groups.items():
        if not members:
            raise RuntimeError(f"load-vast: split {split} is empty; need more sequences")
        arrays = _arrays(members, names)
        np.savez(out / f"{split}.npz", **arrays)  # type: ignore[arg-type]  # numpy stub: ** might fill allow_pickle
        sizes[split] = len(arrays["label"])
        if split == "train":
            protos = class_prototypes(arrays, len(trained))
    assert protos is not None  # groups always has a train split
    m = {"generator_version": "vast", "seed": seed, "sizes": sizes, "wavelengths_nm": wl,
         "classes": list(trained), "unseen_classes": unseen, "conditions": ["dry"],
         "input_hw": [size, size], "source": str(root), "bins": [BIN_LO, BIN_HI],
         "images": "816 px tiles" if tile else "whole image resized",
         "samples": len(samples), "skipped_samples": skipped, "split": "by sequence",
         "sequences": len({s["sequence"] for s in samples}), "no_go_classes": list(NO_GO),
         "friction_judgement_classes": sorted(JUDGEMENT_FRICTION),
         "class_prototypes": np.nan_to_num(protos).tolist(), "hash": manifest.dataset_hash(out, list(sizes))}
    manifest.write_manifest(out, m)
    print(f"load-vast: {len(samples)} samples in {m['sequences']} sequences ({sum(sizes.values())} images), "
          f"{skipped} skipped -> {out}")
    return m
