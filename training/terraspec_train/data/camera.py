"""A real DSLR's spectral sensitivities and its image pipeline.

Sensitivities: Nikon D5100 measured by NPL (colour-science `MSDS_CAMERA_SENSITIVITIES`,
Darrodi et al. 2015), 380-780 nm; zero beyond (the IR-cut filter). Pipeline: raw =
sum(S * E * R), white balance (imperfect gains), exposure, Poisson-Gaussian noise, sRGB
gamma, blur, down/up-sampling to mimic the daemon's perspective warp of 15-150 px ground
cells, 8-bit quantization and JPEG compression.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from functools import lru_cache

import colour
import numpy as np
from PIL import Image, ImageFilter

CAMERA = "Nikon 5100 (NPL)"


@lru_cache(maxsize=8)
def _sens(wl_key: tuple[float, ...]) -> np.ndarray:
    sd = colour.MSDS_CAMERA_SENSITIVITIES[CAMERA]
    wl = np.asarray(wl_key)
    return np.stack([np.interp(wl, sd.wavelengths, sd.values[:, c], left=0.0, right=0.0)
                     for c in range(3)], axis=1)


def sensitivities(wl: np.ndarray) -> np.ndarray:
    """Camera RGB sensitivities [B, 3] on `wl`."""
    return _sens(tuple(float(w) for w in wl))


def camera_rgb(refl: np.ndarray, illum: np.ndarray, wl: np.ndarray) -> np.ndarray:
    """White-balanced linear camera RGB [..., 3] of reflectances [..., B] under `illum`.

    A perfect white reflector maps to (1, 1, 1).
    """
    s = sensitivities(wl) * illum[:, None]
    return (refl @ s) / s.sum(axis=0)


@dataclass(frozen=True)
class CameraState:
    """Per-image camera settings.

    Attributes:
        wb_error: multiplicative white-balance error per channel.
        exposure: linear exposure gain.
        full_well: photo-electrons at white (sets shot noise).
        read_noise: sd of additive noise, fraction of white.
        blur_sigma: Gaussian blur sd in pixels.
        resample_px: cell size in camera pixels before resampling to the input (0 = none).
        jpeg_quality: JPEG quality (0 = no compression).
    """

    wb_error: tuple[float, float, float]
    exposure: float
    full_well: float
    read_noise: float
    blur_sigma: float
    resample_px: int
    jpeg_quality: int


def draw_camera(rng: np.random.Generator, size: int) -> CameraState:
    """Draw camera settings for an image of `size` px (resampling span 14..size-4 px)."""
    wb = tuple(float(v) for v in np.exp(rng.normal(0.0, 0.04, 3)))
    resample = int(rng.integers(14, size - 3)) if rng.random() < 0.6 else 0
    jpeg = int(rng.integers(50, 96)) if rng.random() < 0.7 else 0
    return CameraState(wb, float(2.0 ** rng.normal(0.0, 0.35)), float(rng.uniform(800, 6000)),
                       float(rng.uniform(0.001, 0.006)), float(rng.uniform(0.0, 0.8)), resample, jpeg)


def reference_camera() -> CameraState:
    """Clean settings for the synthetic camera's tiles (its renderer adds its own effects)."""
    return CameraState((1.0, 1.0, 1.0), 1.0, 1e9, 0.0, 0.0, 0, 0)


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB transfer function of linear values in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def develop(linear: np.ndarray, cam: CameraState, rng: np.random.Generator) -> np.ndarray:
    """Turn white-balanced linear RGB [H, W, 3] into a uint8 image through the pipeline."""
    h, w, _ = linear.shape
    x = linear * np.asarray(cam.wb_error) * cam.exposure
    if cam.full_well < 1e8:
        x = rng.poisson(np.clip(x, 0, None) * cam.full_well) / cam.full_well
        x = x + rng.normal(0.0, cam.read_noise, x.shape)
    img = Image.fromarray((srgb_encode(x) * 255.0 + 0.5).astype(np.uint8))
    if cam.blur_sigma > 0.05:
        img = img.filter(ImageFilter.GaussianBlur(cam.blur_sigma))
    if cam.resample_px:
        img = img.resize((cam.resample_px, cam.resample_px), Image.Resampling.BILINEAR,
                         reducing_gap=None).resize((w, h), Image.Resampling.BILINEAR)
    if cam.jpeg_quality:
        buf = io.BytesIO()
        img.save(buf, format="JPEG", quality=cam.jpeg_quality)
        img = Image.open(io.BytesIO(buf.getvalue())).convert("RGB")
    return np.asarray(img, dtype=np.uint8)
