"""Class-specific ground texture as per-pixel mixtures of library spectra.

Every generator works at PX_PER_M pixels per metre (one 0.25 m map cell = 48 px) and
returns periodic maps (FFT noise, periodic Voronoi, wrapped strokes), so the same code
makes training patches and seamless tiles for the synthetic camera. A texture holds
abundances of K endmembers (each drawn from a named class pool of the current split),
and a height map (pixels) for shading. Brightness modulation (`modulation`) is not a
class property: a family picks its style, and photos come from the current split's pool
(PHOTO_POOLS), so no class owns a photo and no photo is in two splits.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import skimage.data
from scipy import ndimage
from scipy.spatial import cKDTree

PX_PER_M = 192.0  # 48 px per 0.25 m cell; 1 px = 5.2 mm of ground


Generator = Callable[[np.random.Generator, int, int, float], "Texture"]


#: scikit-image's shipped surface photos, one pool per split (the demo world uses test's).
PHOTO_POOLS: dict[str, tuple[str, ...]] = {"train": ("brick", "grass"), "val": ("moon",),
                                           "test": ("gravel",), "unseen": ("gravel",)}


@dataclass
class Texture:
    """Abundances [K, H, W] (sum 1 per pixel), height [H, W] in px, endmember pools."""

    abundance: np.ndarray
    height: np.ndarray
    sources: list[str]


@lru_cache(maxsize=8)
def _photo(name: str) -> np.ndarray:
    img = getattr(skimage.data, name)().astype(np.float64)
    if img.ndim == 3:
        img = img.mean(-1)
    standard: np.ndarray = (img - img.mean()) / img.std()
    return standard


def photo_modulation(name: str, h: int, w: int, rng: np.random.Generator, zoom: float = 1.0) -> np.ndarray:
    """A random wrapped crop of a scikit-image photo at `zoom` (photo px per patch px),
    zero mean, unit sd."""
    img = _photo(name)
    if rng.random() < 0.5:
        img = img.T
    y0, x0 = rng.integers(0, img.shape[0]), rng.integers(0, img.shape[1])
    ys = (np.round(np.arange(h) * zoom).astype(int) + y0) % img.shape[0]
    xs = (np.round(np.arange(w) * zoom).astype(int) + x0) % img.shape[1]
    m = img[np.ix_(ys, xs)]
    standard: np.ndarray = (m - m.mean()) / (m.std() + 1e-9)
    return standard


def modulation(style: str, split: str, h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean unit-sd brightness pattern of a family's style: "photo" (a random photo
    of the split's pool at a random scale 0.5-2), "fbm" (fractal noise) or "ridged"."""
    if style == "photo":
        pool = PHOTO_POOLS[split]
        return photo_modulation(str(pool[rng.integers(0, len(pool))]), h, w, rng, float(rng.uniform(0.5, 2.0)))
    if style == "fbm":
        m = sum(0.6**o * noise(rng, h, w, rng.uniform(0.5, 2) * 2.0**o) for o in range(4))
    elif style == "ridged":
        m = sum(0.6**o * (1 - np.abs(noise(rng, h, w, rng.uniform(1, 3) * 2.0**o))) for o in range(3))
    else:
        raise ValueError(f"unknown texture style {style!r}")
    assert isinstance(m, np.ndarray)  # sum() of a non-empty generator of arrays
    standard: np.ndarray = (m - m.mean()) / (m.std() + 1e-9)
    return standard


def noise(rng: np.random.Generator, h: int, w: int, scale_px: float) -> np.ndarray:
    """Periodic Gaussian-filtered noise with correlation length `scale_px`, unit sd."""
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.fftfreq(w)[None, :]
    filt = np.exp(-2.0 * (np.pi * scale_px) ** 2 * (fx**2 + fy**2))
    n = np.real(np.fft.ifft2(np.fft.fft2(rng.normal(size=(h, w))) * filt))
    standard: np.ndarray = (n - n.mean()) / (n.std() + 1e-12)
    return standard


def voronoi(rng: np.random.Generator, h: int, w: int, radius_px: float
            ) -> tuple[np.ndarray, np.ndarray, int]:
    """Periodic Voronoi cells of mean radius `radius_px`: (cell id, edge distance, n cells)."""
    n = max(2, int(h * w / (np.pi * radius_px**2)))
    pts = rng.uniform(0, 1, (n, 2)) * [h, w]
    tree = cKDTree(pts, boxsize=[h, w])  # type: ignore[list-item]  # scipy-stubs wants 2-D; scipy takes [m]
    yy, xx = np.mgrid[0:h, 0:w]
    dist, near = tree.query(np.stack([yy.ravel(), xx.ravel()], 1) + 0.5, k=2)
    d, idx = np.asarray(dist), np.asarray(near)  # arrays for k=2 (the stubs also allow scalars)
    edge = (d[:, 1] - d[:, 0]).reshape(h, w) / 2.0
    return idx[:, 0].reshape(h, w), edge, n


def strokes(rng: np.random.Generator, h: int, w: int, n: int, length: tuple[float, float],
            width: int, angle_sd: float | None = None) -> np.ndarray:
    """Paint `n` wrapped straight strokes; returns stroke index per pixel (-1 = none)."""
    out = np.full((h, w), -1, dtype=np.int64)
    base = rng.uniform(0, np.pi)
    for i in range(n):
        ang = base + rng.normal(0, angle_sd) if angle_sd is not None else rng.uniform(0, np.pi)
        ln = rng.uniform(*length)
        t = np.arange(0.0, ln, 0.7)
        offs = np.arange(width) - (width - 1) / 2.0
        y0, x0 = rng.uniform(0, h), rng.uniform(0, w)
        ys = y0 + np.sin(ang) * t[:, None] + np.cos(ang) * offs[None, :]
        xs = x0 + np.cos(ang) * t[:, None] - np.sin(ang) * offs[None, :]
        out[np.round(ys).astype(int) % h, np.round(xs).astype(int) % w] = i
    return out


def _onehot(labels: np.ndarray, k: int) -> np.ndarray:
    onehot: np.ndarray = (labels[None] == np.arange(k)[:, None, None]).astype(np.float64)
    return onehot


def _soft_mix(rng: np.random.Generator, h: int, w: int, k: int, scale: float) -> np.ndarray:
    logits = np.stack([noise(rng, h, w, scale) for _ in range(k)]) * rng.uniform(1.0, 3.0)
    e = np.exp(logits - logits.max(0))
    shares: np.ndarray = e / e.sum(0)
    return shares


def asphalt(rng: np.random.Generator, h: int, w: int, rough: float) -> Texture:
    """Dark binder with exposed aggregate chips (1-2 cm) and worn, lighter areas."""
    cell, edge, n = voronoi(rng, h, w, rng.uniform(1.5, 3.0))
    exposed = rng.random(n) < rng.uniform(0.25, 0.6)
    chip = exposed[cell] & (edge > 0.4)
    wear = noise(rng, h, w, rng.uniform(10, 30)) > rng.uniform(0.0, 1.2)
    lab = np.where(chip, 1 + (cell % 2), np.where(wear, 3, 0))
    height = rough * 1.5 * chip + 0.3 * rough * noise(rng, h, w, 0.7)
    return Texture(_onehot(lab, 4), height, ["asphalt"] * 4)


def concrete(rng: np.random.Generator, h: int, w: int, rough: float) -> Texture:
    """Smooth cement paste with mottling and fine sand speckle."""
    k = int(rng.integers(2, 4))
    a = _soft_mix(rng, h, w, k, rng.uniform(8, 40))
    height = rough * (0.8 * noise(rng, h, w, 0.6) + 0.5 * noise(rng, h, w, 4))
    return Texture(a, height, ["concrete"] * k)


def gravel(rng: np.random.Generator, h: int, w: int, rough: float) -> Texture:
    """Packed stones (2-5 cm) of several rock spectra with dark crevices."""
    k = int(rng.integers(3, 5))
    cell, edge, n = voronoi(rng, h, w, rng.uniform(4, 10))
    lab = rng.integers(0, k, n)[cell]
    dome = np.sqrt(np.clip(edge, 0, None))
    height = (0.5 + 1.0 * rough) * dome
    return Texture(_onehot(lab, k), height, ["gravel"] * k)


def sand(rng: np.random.Generator, h: int, w: int, rough: float) -> Texture:
    """Grain speckle of two sands with wind ripples (5-15 cm)."""
    k = 2
    p = np.clip(0.5 + 0.25 * noise(rng, h, w, 0.5) + 0.2 * noise(rng, h, w, 6), 0, 1)
    a = np.stack([p, 1 - p])
    ang, lam = rng.uniform(0, np.pi), rng.uniform(10, 30)
    yy, xx = np.mgrid[0:h, 0:w]
    # Integer wave numbers along each axis keep ripples periodic on the tile.
    ky = np.round(h / lam * np.sin(ang)) / h
    kx = np.round(w / lam * np.cos(ang)) / w
    ripple = np.sin(2 * np.pi * (ky * yy + kx * xx))
    height = rough * (2.0 * ripple + 0.4 * noise(rng, h, w, 0.6))
    return Texture(a, height, ["sand"] * k)


def soil(rng: np.random.Generator, h: int, w: int, rough: float) -> Texture:
    """Mottled soil of 2-3 spectra with clods (1.5-4 cm)."""
    k = int(rng.integers(2, 4))
    a = _soft_mix(rng, h, w, k, rng.uniform(4, 20))
    _, edge, _ = voronoi(rng, h, w, rng.uniform(3, 8))
    height = rough * (1.5 * np.sqrt(np.clip(edge, 0, None)) + 0.5 * noise(rng, h, w, 1))
    return Texture(a, height, ["soil"] * k)


def grass(rng: np.random.Generator, h: int, w: int, rough: float) -> Texture:
    """Blades (5-15 cm) of 2-3 canopy spectra over visible soil."""
    k = int(rng.integers(2, 4))
    cover = rng.uniform(0.6, 0.95)
    n = int(cover * h * w / 14.0)
    st = strokes(rng, h, w, n, (8, 28), 1, angle_sd=rng.uniform(0.3, 1.5))
    blade = rng.integers(0, k, n + 1)
    lab = np.where(st >= 0, 1 + blade[st], 0)
    height = (st >= 0) * (1.0 + 2.0 * rough) + 0.3 * noise(rng, h, w, 1)
    return Texture(_onehot(lab, k + 1), height, ["soil"] + ["grass"] * k)


def mulch(rng: np.random.Generator, h: int, w: int, rough: float) -> Texture:
    """Overlapping bark, wood and litter chips (3-8 cm) over a dark litter base."""
    k = int(rng.integers(3, 5))
    n = int(h * w / 25.0)
    st = strokes(rng, h, w, n, (6, 16), int(rng.integers(2, 4)))
    chip = rng.integers(1, k, n + 1)
    lab = np.where(st >= 0, chip[st], 0)
    height = (st >= 0) * (0.5 + 1.5 * rough) * (1 + (st % 3)) / 2
    return Texture(_onehot(lab, k), height, ["mulch"] * k)


def tile(rng: np.random.Generator, h: int, w: int, rough: float) -> Texture:
    """Square tiles (10-30 cm) of 1-2 tile spectra with concrete grout lines."""
    size = int(rng.choice([d for d in range(24, 97) if h % d == 0 and w % d == 0] or [h]))
    gw = int(rng.integers(1, 3))
    yy, xx = np.mgrid[0:h, 0:w]
    oy, ox = rng.integers(0, size, 2)
    grout = (((yy + oy) % size) < gw) | (((xx + ox) % size) < gw)
    tid = ((yy + oy) // size) * 1000 + (xx + ox) // size
    second = (tid * 7919 + int(rng.integers(0, 1 << 20))) % 3 == 0
    lab = np.where(grout, 0, np.where(second, 2, 1))
    height = (~grout) * (1.0 + rough) + 0.2 * rough * noise(rng, h, w, 0.7)
    return Texture(_onehot(lab, 3), height, ["concrete", "tile", "tile"])


def smooth(pool: str) -> Generator:
    """A smooth coating (road paint, metal plates): 1-2 spectra, low macrotexture."""
    def gen(rng: np.random.Generator, h: int, w: int, rough: float) -> Texture:
        k = int(rng.integers(1, 3))
        a = _soft_mix(rng, h, w, k, rng.uniform(10, 40))
        height = 0.3 * rough * noise(rng, h, w, 0.8)
        return Texture(a, height, [pool] * k)
    gen.__doc__ = f"A smooth surface of 1-2 {pool} spectra."
    return gen


def like(generator: Generator, pool: str) -> Generator:
    """Reuse a generator's structure with endmembers from another class pool."""
    def gen(rng: np.random.Generator, h: int, w: int, rough: float) -> Texture:
        t = generator(rng, h, w, rough)
        t.sources = [pool] * len(t.sources)
        return t
    gen.__doc__ = f"{generator.__name__}-like structure with {pool} spectra."
    return gen


GENERATORS: dict[str, Generator] = {
    "asphalt": asphalt, "concrete": concrete, "gravel": gravel, "sand": sand, "soil": soil,
    "grass": grass, "mulch": mulch, "tile": tile,
    "char": like(soil, "char"), "paint": smooth("paint"), "metal": smooth("metal"),
}


def make_texture(cls: str, rng: np.random.Generator, h: int, w: int, roughness: float,
                 zoom: float = 1.0) -> Texture:
    """Generate a texture for class `cls` of size h x w at PX_PER_M, its features scaled
    by `zoom` (generated at h/zoom and resampled periodically)."""
    if abs(zoom - 1.0) < 1e-6:
        return GENERATORS[cls](rng, h, w, roughness)
    gh, gw = max(8, int(round(h / zoom))), max(8, int(round(w / zoom)))
    t = GENERATORS[cls](rng, gh, gw, roughness)
    f = (h / gh, w / gw)
    ab = np.stack([ndimage.zoom(a, f, order=1, mode="grid-wrap", grid_mode=True) for a in t.abundance])
    ab = np.clip(ab, 0, None)
    ab /= np.maximum(ab.sum(0, keepdims=True), 1e-9)
    height = ndimage.zoom(t.height, f, order=1, mode="grid-wrap", grid_mode=True) * zoom
    return Texture(ab, height, t.sources)
