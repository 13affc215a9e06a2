"""From scene radiance to an 8-bit patch: optics, auto-exposure, sensor, colour pipeline.

Order, as in a camera: vignetting and lens blur act on the optical image; motion blur
over the exposure time; the sensor collects electrons (Poisson shot noise, Gaussian
read noise, full-well clipping) behind a Bayer mosaic or a three-layer/three-chip
sensor; analog gain, ADC clip, digital gain; demosaicing (bilinear); white balance
with the camera's estimation error; colour matrix; tone curve and gamma; 8-bit; the
daemon's warp to the cell (down/up-sampling); JPEG.

Auto-exposure meters the frame (half the patch, half the rest of the scene at a random
reflectance, with a metering error) and sets exposure time first (up to the family's
limit), then analog gain, then digital gain so the metered level lands on the
family's target. What a real camera reports is stored per patch: exposure time,
analog and digital gain, white-balance gains.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from PIL import Image
from scipy import ndimage

#: Fraction of the full well a perfect white fills per lux-second at analog gain 1: sunlight
#: (60 klx) then needs ~1/3000 s, a 100 lx lamp ~1/5 s (f/2-class robot lens, judgement).
WELL_PER_LUX_S = 0.05
T_MIN_S = 1.0 / 16000


@dataclass(frozen=True)
class CameraMeta:
    """What the camera knows about a shot (stored in the dataset)."""

    exposure_s: float
    analog_gain: float
    digital_gain: float
    wb_gains: tuple[float, float, float]


def bayer_mask(h: int, w: int) -> np.ndarray:
    """RGGB colour filter array as a one-hot [H, W, 3] mask."""
    m = np.zeros((h, w, 3))
    m[0::2, 0::2, 0] = 1
    m[0::2, 1::2, 1] = 1
    m[1::2, 0::2, 1] = 1
    m[1::2, 1::2, 2] = 1
    return m


def demosaic_bilinear(mosaic: np.ndarray) -> np.ndarray:
    """Bilinear demosaicing of an RGGB mosaic [H, W] -> [H, W, 3]."""
    h, w = mosaic.shape
    mask = bayer_mask(h, w)
    k_rb = np.array([[0.25, 0.5, 0.25], [0.5, 1.0, 0.5], [0.25, 0.5, 0.25]])
    k_g = np.array([[0.0, 0.25, 0.0], [0.25, 1.0, 0.25], [0.0, 0.25, 0.0]])
    out = np.empty((h, w, 3))
    for c, k in ((0, k_rb), (1, k_g), (2, k_rb)):
        out[..., c] = ndimage.convolve(mosaic * mask[..., c], k, mode="mirror")
    return out


def vignette(h: int, w: int, strength: float, rng: np.random.Generator) -> np.ndarray:
    """Irradiance falloff over a patch cut from a random place of the frame (cos^4-like)."""
    cy, cx = rng.uniform(-1, 1, 2)
    yy, xx = np.mgrid[0:h, 0:w]
    span = rng.uniform(0.1, 0.4)  # the patch's share of the frame's half-width
    r2 = (cy + span * (yy / h - 0.5)) ** 2 + (cx + span * (xx / w - 0.5)) ** 2
    falloff: np.ndarray = 1.0 - strength * np.clip(r2, 0, 2) / 2
    return falloff


def motion_blur(img: np.ndarray, length_px: float, angle: float) -> np.ndarray:
    """Blur along a line of `length_px` at `angle` (rad)."""
    n = int(np.ceil(length_px)) | 1
    k = np.zeros((n, n))
    c = n // 2
    for t in np.linspace(-length_px / 2, length_px / 2, 4 * n):
        k[int(round(c + t * np.sin(angle))), int(round(c + t * np.cos(angle)))] = 1
    k /= k.sum()
    return np.stack([ndimage.convolve(img[..., i], k, mode="wrap") for i in range(3)], -1)


TONES = ("srgb", "gamma_s_curve", "reinhard", "aces")
#: A family's tone that draws a parametric curve per shot (ToneParams) instead of a named one.
RANDOM_TONE = "random"


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB transfer function of linear values in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def tone(x: np.ndarray, curve: str, contrast: float) -> np.ndarray:
    """Linear -> display value in [0, 1] by a named tone curve."""
    x = np.clip(x, 0.0, None)
    if curve == "srgb":
        return srgb_encode(x)
    if curve == "gamma_s_curve":
        y = np.clip(x, 0, 1) ** (1 / 2.2)
        s_curve: np.ndarray = (1 - contrast) * y + contrast * (3 * y**2 - 2 * y**3)
        return s_curve
    if curve == "reinhard":
        white = 2.0
        return srgb_encode(x * (1 + x / white**2) / (1 + x) * 1.6)
    if curve == "aces":  # Narkowicz's fit of the ACES filmic curve
        return srgb_encode((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14))
    raise ValueError(f"unknown tone curve {curve!r}")


@dataclass(frozen=True)
class ToneParams:
    """A parametric tone curve (the `random` family draws one per shot): exposure bias,
    a Reinhard shoulder with white point `white`, a power law 1/`gamma` and an S-curve of
    strength `contrast` (negative: flatter)."""

    bias: float
    white: float
    gamma: float
    contrast: float

    @staticmethod
    def draw(rng: np.random.Generator, contrast: tuple[float, float]) -> ToneParams:
        """Bias 0.7-1.4 (log-uniform), white point 1-8, gamma 1.8-2.6, contrast in `contrast`."""
        return ToneParams(float(np.exp(rng.uniform(np.log(0.7), np.log(1.4)))), float(rng.uniform(1.0, 8.0)),
                          float(rng.uniform(1.8, 2.6)), float(rng.uniform(*contrast)))


def random_tone(x: np.ndarray, p: ToneParams) -> np.ndarray:
    """Linear -> display value in [0, 1] by the parametric curve `p` (white maps to 1)."""
    x = np.clip(x * p.bias, 0.0, None)
    shoulder = x * (1 + x / p.white**2) / (1 + x)
    y = np.clip(shoulder * (1 + 1 / p.white) / (1 + 1 / p.white**2), 0.0, 1.0) ** (1 / p.gamma)
    out: np.ndarray = np.clip((1 - p.contrast) * y + p.contrast * (3 * y**2 - 2 * y**3), 0.0, 1.0)
    return out


def sharpen(display: np.ndarray, amount: float, sigma_px: float = 1.0) -> np.ndarray:
    """Unsharp mask of a display image [H, W, 3] in [0, 1], as camera pipelines apply before JPEG."""
    soft = np.stack([ndimage.gaussian_filter(display[..., c], sigma_px, mode="wrap") for c in range(3)], -1)
    out: np.ndarray = np.clip(display + amount * (display - soft), 0.0, 1.0)
    return out


def auto_exposure(metered: float, lux: float, target: float, t_max: float, gain_max: float
                  ) -> tuple[float, float, float]:
    """(exposure s, analog gain, digital gain) putting `metered` reflectance on `target`."""
    need = target / max(1e-4, metered) / (WELL_PER_LUX_S * lux)  # t * a * d
    t = float(np.clip(need, T_MIN_S, t_max))
    a = float(np.clip(need / t, 1.0, gain_max))
    return t, a, need / (t * a)


def jpeg(img: Image.Image, quality: int) -> Image.Image:
    """JPEG round trip at `quality`."""
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=quality)
    return Image.open(io.BytesIO(buf.getvalue())).convert("RGB")


def resample(img: Image.Image, px: int) -> Image.Image:
    """Down-sample to px and back (the daemon's warp of a 15-150 px cell to the input)."""
    w, h = img.size
    return img.resize((px, px), Image.Resampling.BILINEAR, reducing_gap=None).resize(
        (w, h), Image.Resampling.BILINEAR)
