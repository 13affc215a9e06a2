"""Camera spectral sensitivities and their colour matrices.

Three kinds: the DSLR sets colour-science ships (Nikon D5100 and Sigma SD Merrill, both
measured by NPL, Darrodi et al. 2015); a "CIE camera" whose sensitivities are the CIE
1931 2-degree colour-matching functions, with a fitted colour matrix; and randomly
perturbed smooth sensitivities (Gaussian bands with random centres and widths, an IR-cut
edge at a random wavelength and a random NIR leak, as in cheap robot cameras). A camera's
colour matrix (camera RGB -> linear sRGB, white preserved) is fitted by least squares on
the ISO 17321-1 chart under D65.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import colour
import numpy as np

#: XYZ -> linear sRGB (IEC 61966-2-1, D65 white): the target of every colour matrix.
XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])
RIDGE = 0.05  # relative ridge weight of the colour-matrix fit
SHIPPED = ("Nikon 5100 (NPL)", "Sigma SDMerill (NPL)")
CIE_OBSERVER = "CIE 1931 2 Degree Standard Observer"


@dataclass(frozen=True)
class Sensor:
    """Sensitivities [B, 3] on the band grid and the camera -> linear sRGB matrix [3, 3]."""

    name: str
    sens: np.ndarray
    ccm: np.ndarray


def _interp(wl: np.ndarray, src_wl: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(wl, src_wl, values[:, c], left=0.0, right=0.0) for c in range(3)], 1)


@lru_cache(maxsize=4)
def _chart(wl_key: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(chart reflectances [24, B], D65 [B], CIE 1931 CMFs [B, 3]) on the grid."""
    wl = np.asarray(wl_key)
    chart = colour.SDS_COLOURCHECKERS["ISO 17321-1"]
    refl = np.stack([np.interp(wl, sd.wavelengths, sd.values) for sd in chart.values()])
    d65 = colour.SDS_ILLUMINANTS["D65"]
    ill = np.interp(wl, d65.wavelengths, d65.values)
    cmf = colour.MSDS_CMFS[CIE_OBSERVER]
    return refl, ill, _interp(wl, cmf.wavelengths, cmf.values)


def fit_ccm(sens: np.ndarray, wl: np.ndarray) -> np.ndarray:
    """Camera RGB (white-balanced under D65) -> linear sRGB, rows summing to 1."""
    refl, ill, cmf = _chart(tuple(float(w) for w in wl))
    cam = refl @ (sens * ill[:, None])
    cam = cam / (sens * ill[:, None]).sum(0)
    xyz = refl @ (cmf * ill[:, None]) / (cmf[:, 1] * ill).sum()
    srgb = xyz @ XYZ_TO_SRGB.T
    # Ridge toward the identity, as camera makers tune matrices: an exact fit of a sensor
    # with strongly overlapping bands (Foveon) has entries of +-6 and amplifies every
    # small spectral difference and all noise into saturated colour.
    lam = RIDGE * np.trace(cam.T @ cam) / 3
    m = np.linalg.solve(cam.T @ cam + lam * np.eye(3), cam.T @ srgb + lam * np.eye(3)).T
    white_preserving: np.ndarray = m / m.sum(1, keepdims=True)
    return white_preserving


def shipped(name: str, wl: np.ndarray) -> Sensor:
    """A colour-science DSLR set (zero outside its measured range: the IR-cut filter)."""
    sd = colour.MSDS_CAMERA_SENSITIVITIES[name]
    s = _interp(wl, sd.wavelengths, sd.values)
    return Sensor(name, s, fit_ccm(s, wl))


def cie_camera(wl: np.ndarray) -> Sensor:
    """Sensitivities = CIE 1931 CMFs (X, Y, Z as the three channels); its colour matrix
    is fitted like any camera's (close to XYZ -> sRGB after white balance)."""
    _, _, cmf = _chart(tuple(float(w) for w in wl))
    s = cmf / cmf[:, 1].max()
    return Sensor("CIE 1931 observer + fitted matrix", s, fit_ccm(s, wl))


def smooth_random(wl: np.ndarray, rng: np.random.Generator) -> Sensor:
    """Random smooth RGB bands: centres 600/540/455 nm +-15, widths 25-55 nm, IR cut at
    650-720 nm with a 0-8 % leak beyond it."""
    centres = np.array([600.0, 540.0, 455.0]) + rng.uniform(-15, 15, 3)  # R, G, B
    widths = rng.uniform(25, 55, 3)
    s = np.exp(-0.5 * ((wl[:, None] - centres[None]) / widths[None]) ** 2)
    s[:, 2] += 0.15 * np.exp(-0.5 * ((wl - 600.0) / 30.0) ** 2) * rng.uniform(0, 1)  # blue's red bump
    cut = rng.uniform(650, 720)
    ir = 1.0 / (1.0 + np.exp((wl - cut) / 8.0))
    leak = rng.uniform(0.0, 0.08) * np.exp(-0.5 * ((wl - 850.0) / 80.0) ** 2)
    s = s * ir[:, None] + leak[:, None]
    s = s / s.max(0)
    return Sensor("smooth random", s, fit_ccm(s, wl))
