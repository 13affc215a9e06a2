"""Daylight: CIE D-series illuminants at varied correlated colour temperature.

Sun-lit scenes use 4,500-6,500 K, overcast 6,500-8,000 K, low sun 4,000-4,800 K (the
D series is defined from 4,000 K); shadowed ground is lit by skylight alone, modelled
as D at 10,000-14,000 K and 15-40 % of the direct level (CIE 015:2018; Wyszecki &
Stiles 1982, ch. 3). Shading comes from the texture's height map (Lambert's law).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import colour
import numpy as np

#: (CCT range K, sun elevation range deg, ambient fraction range) per sky type.
SKIES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "sun": ((4500.0, 6500.0), (30.0, 70.0), (0.25, 0.45)),
    "overcast": ((6500.0, 8000.0), (40.0, 80.0), (0.75, 0.95)),
    "low_sun": ((4000.0, 4800.0), (8.0, 25.0), (0.2, 0.4)),
}
SHADOW_PROB = 0.15  # chance that a shadow edge crosses a sun-lit patch


@lru_cache(maxsize=4096)
def _daylight(cct_rounded: int, wl_key: tuple[float, ...]) -> np.ndarray:
    # CIE D: CCT on the 1968 radiation-constant scale (c2 = 1.4388e-2, not 1.4380e-2).
    xy = colour.temperature.CCT_to_xy_CIE_D(cct_rounded * 1.4388 / 1.4380)
    sd = colour.sd_CIE_illuminant_D_series(xy)
    wl = np.asarray(wl_key)
    return np.interp(wl, sd.wavelengths, sd.values) / 100.0


def daylight(cct: float, wl: np.ndarray) -> np.ndarray:
    """Relative spectral power of CIE daylight at `cct` kelvin on `wl` (1 at 560 nm)."""
    return _daylight(int(round(cct / 10.0)) * 10, tuple(float(w) for w in wl))


@dataclass(frozen=True)
class Lighting:
    """Illumination of one patch.

    Attributes:
        sky: sky type (a SKIES key).
        cct: correlated colour temperature of the direct light, K.
        sun_elev_deg, sun_azim_deg: direction of the direct light.
        ambient: fraction of diffuse (direction-free) light.
        shadow: whether a shadow edge crosses the patch.
        shadow_cct, shadow_level: skylight in the shadow.
    """

    sky: str
    cct: float
    sun_elev_deg: float
    sun_azim_deg: float
    ambient: float
    shadow: bool
    shadow_cct: float
    shadow_level: float


def draw_lighting(rng: np.random.Generator) -> Lighting:
    """Draw a sky type and its parameters."""
    sky = str(rng.choice(list(SKIES), p=[0.5, 0.3, 0.2]))
    (c0, c1), (e0, e1), (a0, a1) = SKIES[sky]
    shadow = sky != "overcast" and bool(rng.random() < SHADOW_PROB)
    return Lighting(sky, float(rng.uniform(c0, c1)), float(rng.uniform(e0, e1)),
                    float(rng.uniform(0, 360)), float(rng.uniform(a0, a1)), shadow,
                    float(rng.uniform(10000, 14000)), float(rng.uniform(0.15, 0.4)))


def reference_lighting() -> Lighting:
    """Fixed noon daylight used for the synthetic camera's tiles."""
    return Lighting("sun", 6000.0, 55.0, 135.0, 0.35, False, 12000.0, 0.3)


def shading(height: np.ndarray, light: Lighting) -> np.ndarray:
    """Per-pixel irradiance factor from a height map (in pixels), flat ground = 1."""
    gy, gx = np.gradient(height)
    norm = np.sqrt(gx**2 + gy**2 + 1.0)
    el, az = np.radians(light.sun_elev_deg), np.radians(light.sun_azim_deg)
    s = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    lam = np.clip((-gx * s[0] - gy * s[1] + s[2]) / norm, 0.0, None) / s[2]
    return light.ambient + (1.0 - light.ambient) * lam
