"""Illumination: spectra, geometry and level of the light on one patch.

Kinds (each family draws from its own mix, `families.py`):
- `sun`: CIE D-series daylight 4,500-6,500 K, sun 30-70 deg, 25-45 % diffuse, 30-100 klx;
- `low_sun`: a Planckian (blackbody) 2,800-4,500 K sun at 8-25 deg with bluer skylight
  (D 7,000-10,000 K) as the diffuse part, 2-20 klx;
- `overcast`: D 6,500-8,000 K, 75-95 % diffuse, 3-20 klx;
- `shade`: skylight only, D 9,000-14,000 K mixed with 0-30 % of green-tinted light
  reflected off vegetation (a canopy spectrum), 1-10 klx;
- `led`: a white LED of the CIE 015:2018 LED series (B1-B5, BH1, V1, V2), street or
  robot lamp, 20-500 lx, no NIR;
- `fluorescent`: a tri-phosphor tube (colour-science light sources), 100-800 lx.
A sun-lit patch has a soft shadow edge with probability SHADOW_PROB; the shadow gets the
diffuse light only. Shading comes from the texture's height map (Lambert's law).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import colour
import numpy as np

SHADOW_PROB = 0.15  # chance that a shadow edge crosses a sun-lit patch
LEDS = ("LED-B1", "LED-B2", "LED-B3", "LED-B4", "LED-B5", "LED-BH1", "LED-V1", "LED-V2")
FLUORESCENT = ("F32T8/TL841 (Triphosphor)", "F32T8/TL835 (Triphosphor)", "Triphosphor FL")
KINDS = ("sun", "low_sun", "overcast", "shade", "led", "fluorescent")


@lru_cache(maxsize=4096)
def _daylight(cct_rounded: int, wl_key: tuple[float, ...]) -> np.ndarray:
    # CIE D: CCT on the 1968 radiation-constant scale (c2 = 1.4388e-2, not 1.4380e-2).
    xy = colour.temperature.CCT_to_xy_CIE_D(cct_rounded * 1.4388 / 1.4380)
    sd = colour.sd_CIE_illuminant_D_series(xy)
    wl = np.asarray(wl_key)
    spd: np.ndarray = np.interp(wl, sd.wavelengths, sd.values) / 100.0
    return spd


def _key(wl: np.ndarray) -> tuple[float, ...]:
    return tuple(float(w) for w in wl)


def daylight(cct: float, wl: np.ndarray) -> np.ndarray:
    """Relative spectral power of CIE daylight at `cct` kelvin on `wl` (1 at 560 nm)."""
    return _daylight(int(round(cct / 10.0)) * 10, _key(wl))


def blackbody(cct: float, wl: np.ndarray) -> np.ndarray:
    """Planck's law at `cct` kelvin on `wl`, 1 at 560 nm."""
    c2 = 1.4388e-2

    def planck(lam_nm: np.ndarray) -> np.ndarray:
        lam = lam_nm * 1e-9
        return 1.0 / (lam**5 * (np.exp(c2 / (lam * cct)) - 1.0))
    spd: np.ndarray = planck(np.asarray(wl, float)) / planck(np.array(560.0))
    return spd


@lru_cache(maxsize=64)
def _table_light(name: str, wl_key: tuple[float, ...]) -> np.ndarray:
    sd = colour.SDS_ILLUMINANTS.get(name) or colour.SDS_LIGHT_SOURCES[name]
    wl = np.asarray(wl_key)
    v = np.interp(wl, sd.wavelengths, sd.values, left=0.0, right=0.0)
    spd: np.ndarray = v / np.interp(560.0, wl, v)
    return spd


def table_light(name: str, wl: np.ndarray) -> np.ndarray:
    """A tabulated source (LED, fluorescent), zero outside its table, 1 at 560 nm."""
    return _table_light(name, _key(wl))


@dataclass(frozen=True)
class Illumination:
    """The light on one patch.

    Attributes:
        kind: a KINDS entry.
        direct, diffuse: spectral power [B] of the directional and the diffuse part, each
            normalised to 1 at 560 nm; `ambient` is the diffuse share of the level.
        sun_elev_deg, sun_azim_deg: direction of the direct light.
        ambient: fraction of diffuse light.
        shadow: whether a shadow edge crosses the patch.
        shadow_level: diffuse level in the shadow, fraction of full light.
        lux: illuminance on the ground (sets exposure and noise).
    """

    kind: str
    direct: np.ndarray
    diffuse: np.ndarray
    sun_elev_deg: float
    sun_azim_deg: float
    ambient: float
    shadow: bool
    shadow_level: float
    lux: float

    def total(self) -> np.ndarray:
        """Spectral power of the full light on flat unshadowed ground."""
        return (1 - self.ambient) * self.direct + self.ambient * self.diffuse


def _loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def draw_illumination(kind: str, wl: np.ndarray, rng: np.random.Generator,
                      canopy: np.ndarray | None = None) -> Illumination:
    """Draw one illumination of `kind` on band grid `wl` (`canopy`: a reflectance for shade)."""
    az = float(rng.uniform(0, 360))
    if kind == "sun":
        d = daylight(rng.uniform(4500, 6500), wl)
        return Illumination(kind, d, daylight(rng.uniform(8000, 12000), wl), rng.uniform(30, 70), az,
                            rng.uniform(0.25, 0.45), bool(rng.random() < SHADOW_PROB),
                            rng.uniform(0.15, 0.4), _loguniform(rng, 30e3, 100e3))
    if kind == "low_sun":
        return Illumination(kind, blackbody(rng.uniform(2800, 4500), wl), daylight(rng.uniform(7000, 10000), wl),
                            rng.uniform(8, 25), az, rng.uniform(0.2, 0.4), bool(rng.random() < SHADOW_PROB),
                            rng.uniform(0.15, 0.4), _loguniform(rng, 2e3, 20e3))
    if kind == "overcast":
        d = daylight(rng.uniform(6500, 8000), wl)
        return Illumination(kind, d, d, rng.uniform(40, 80), az, rng.uniform(0.75, 0.95), False, 1.0,
                            _loguniform(rng, 3e3, 20e3))
    if kind == "shade":
        sky = daylight(rng.uniform(9000, 14000), wl)
        if canopy is not None:
            g = canopy / max(1e-6, float(np.interp(560.0, wl, canopy)))
            sky = sky * (1 - (m := rng.uniform(0, 0.3))) + m * sky * g
        return Illumination(kind, sky, sky, 60.0, az, 1.0, False, 1.0, _loguniform(rng, 1e3, 10e3))
    if kind in ("led", "fluorescent"):
        src = table_light(str(rng.choice(LEDS if kind == "led" else FLUORESCENT)), wl)
        lux = _loguniform(rng, 20, 500) if kind == "led" else _loguniform(rng, 100, 800)
        return Illumination(kind, src, src, rng.uniform(45, 85), az, rng.uniform(0.3, 0.6), False, 1.0, lux)
    raise ValueError(f"unknown light kind {kind!r}")


def reference_illumination(wl: np.ndarray) -> Illumination:
    """Fixed noon daylight (6,000 K, sun at 55 deg) for the synthetic camera's tiles."""
    return Illumination("sun", daylight(6000.0, wl), daylight(10000.0, wl), 55.0, 135.0, 0.35, False, 0.3, 60e3)


def shading(height: np.ndarray, light: Illumination) -> np.ndarray:
    """Per-pixel irradiance factor from a height map (in pixels), flat ground = 1."""
    gy, gx = np.gradient(height)
    norm = np.sqrt(gx**2 + gy**2 + 1.0)
    el, az = np.radians(light.sun_elev_deg), np.radians(light.sun_azim_deg)
    s = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    lam = np.clip((-gx * s[0] - gy * s[1] + s[2]) / norm, 0.0, None) / s[2]
    irradiance: np.ndarray = light.ambient + (1.0 - light.ambient) * lam
    return irradiance
