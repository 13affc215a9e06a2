"""Surface conditions (dry, wet, icy) as physical transforms of reflectance, and friction.

Wet: a water film over a rough surface, after Lekner & Dorf (1988, Appl. Opt. 27(7)):
light that enters the film is partly trapped by total internal reflection at the
water-air interface, so the surface darkens, more so the brighter it is; on top, water's
own absorption (Hale & Querry 1973; Kou et al. 1993) removes light near 970 nm.
Icy: glaze ice (optically like a water film, n = 1.31, ice absorption from Warren &
Brandt 2008) plus frost, a fine-grained scatterer that is bright in the visible and
absorbs in the NIR (snow-like albedo, Wiscombe & Warren 1980), as an extra endmember.
Friction: per-class dry/wet/icy ranges (docs/training.md lists the sources); within a
range the value follows surface macrotexture (dry) and the severity of the film (wet,
icy), plus scatter, so it is partly observable and partly not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONDITIONS: tuple[str, ...] = ("dry", "wet", "icy")

_ABS_NM = np.array([400, 500, 600, 650, 700, 750, 800, 850, 900, 920, 950, 970, 1000], float)
#: Absorption coefficient of liquid water, 1/mm (Hale & Querry 1973, Kou et al. 1993).
_WATER_ABS = np.array([1e-5, 3e-5, 2.2e-4, 3.4e-4, 6.5e-4, 2.6e-3, 2.0e-3, 4.3e-3,
                       6.8e-3, 1.7e-2, 3.9e-2, 4.5e-2, 3.6e-2])
#: Absorption coefficient of ice, 1/mm (Warren & Brandt 2008), same wavelengths.
_ICE_ABS = np.array([1e-5, 2e-5, 2.3e-4, 3.0e-4, 6.2e-4, 1.2e-3, 2.1e-3, 3.5e-3,
                     6.5e-3, 1.0e-2, 1.6e-2, 1.8e-2, 2.3e-2])
#: Frost albedo is exp(-FROST_K * sqrt(abs_ice)); FROST_K = 2.35 mm^-1/2 gives 0.95 at
#: 500 nm, 0.83 at 900 nm and 0.70 at 1000 nm, as for ~0.2 mm grains.
FROST_K = 2.35
FROST_VIS = 0.97  # frost albedo ceiling in the visible (impurities, thin layer)
DIFFUSE_PATH = 2.0  # mean path length factor of diffuse light crossing a film


def _interp(table: np.ndarray, wl: np.ndarray) -> np.ndarray:
    return np.interp(wl, _ABS_NM, table)


def film(refl: np.ndarray, wl: np.ndarray, n: float, abs_table: np.ndarray,
         thickness_mm: float, coverage: float) -> np.ndarray:
    """Reflectance under a transparent film (Lekner & Dorf 1988) on `coverage` of the area.

    `refl` is [..., B] on wavelengths `wl`; thickness in mm; coverage in [0, 1].
    """
    r_e = ((n - 1) / (n + 1)) ** 2  # normal-incidence Fresnel reflectance
    r_i = 1.0 - (1.0 - r_e) / n**2  # internal reflectance for diffuse light
    t2 = np.exp(-2 * DIFFUSE_PATH * _interp(abs_table, wl) * thickness_mm)
    covered = (1 - r_e) * (1 - r_i) * refl * t2 / (1 - r_i * refl * t2)
    return (1 - coverage) * refl + coverage * covered


def frost_spectrum(wl: np.ndarray) -> np.ndarray:
    """Albedo of a frost layer on wavelengths `wl`."""
    return FROST_VIS * np.exp(-FROST_K * np.sqrt(_interp(_ICE_ABS, wl)))


@dataclass(frozen=True)
class ConditionState:
    """One drawn surface condition.

    Attributes:
        condition: "dry", "wet" or "icy".
        severity: 0 (barely) .. 1 (fully wet / iced); 0 for dry.
        thickness_mm: water or glaze ice thickness.
        frost_cover: fraction of the area under frost (icy only).
    """

    condition: str
    severity: float
    thickness_mm: float
    frost_cover: float


def condition_at(condition: str, severity: float) -> ConditionState:
    """The film parameters of a condition at a given severity (ignored for dry)."""
    s = float(severity)
    if condition == "dry":
        return ConditionState("dry", 0.0, 0.0, 0.0)
    if condition == "wet":
        return ConditionState("wet", s, 0.2 + 1.8 * s, 0.0)
    if condition == "icy":
        return ConditionState("icy", s, 0.5 + 2.5 * s, 0.15 + 0.6 * s)
    raise ValueError(f"unknown condition {condition!r}")


def draw_condition(condition: str, rng: np.random.Generator) -> ConditionState:
    """Draw a condition's severity uniformly in [0, 1]."""
    return condition_at(condition, 0.0 if condition == "dry" else float(rng.uniform(0.0, 1.0)))


def apply_condition(endmembers: np.ndarray, wl: np.ndarray, state: ConditionState) -> np.ndarray:
    """Transform endmember spectra [K, B] for the condition (frost is a separate endmember)."""
    if state.condition == "dry":
        return endmembers
    if state.condition == "wet":
        return film(endmembers, wl, 1.333, _WATER_ABS, state.thickness_mm, 0.5 + 0.5 * state.severity)
    return film(endmembers, wl, 1.31, _ICE_ABS, state.thickness_mm, 1.0)


#: Friction coefficient ranges (lo, hi) per class and condition; sources in docs/training.md.
FRICTION: dict[str, dict[str, tuple[float, float]]] = {
    "asphalt": {"dry": (0.70, 0.90), "wet": (0.45, 0.70), "icy": (0.05, 0.20)},
    "concrete": {"dry": (0.70, 0.90), "wet": (0.50, 0.80), "icy": (0.05, 0.20)},
    "gravel": {"dry": (0.55, 0.65), "wet": (0.45, 0.60), "icy": (0.10, 0.25)},
    "sand": {"dry": (0.40, 0.60), "wet": (0.40, 0.60), "icy": (0.10, 0.25)},
    "soil": {"dry": (0.60, 0.70), "wet": (0.35, 0.55), "icy": (0.08, 0.20)},
    "grass": {"dry": (0.35, 0.55), "wet": (0.20, 0.35), "icy": (0.05, 0.15)},
    "mulch": {"dry": (0.45, 0.60), "wet": (0.30, 0.45), "icy": (0.08, 0.20)},
    "tile": {"dry": (0.50, 0.70), "wet": (0.20, 0.40), "icy": (0.03, 0.10)},
    "char": {"dry": (0.55, 0.70), "wet": (0.35, 0.50), "icy": (0.08, 0.20)},
    "paint": {"dry": (0.50, 0.70), "wet": (0.30, 0.45), "icy": (0.03, 0.12)},
    "metal": {"dry": (0.45, 0.60), "wet": (0.20, 0.35), "icy": (0.03, 0.10)},
}
FRICTION_SCATTER = 0.015  # sd of the unobservable part (test-to-test repeatability)


def friction_position(state: ConditionState, roughness: float) -> float:
    """Where in its class/condition range the friction lies, 0 (lo) .. 1 (hi).

    Dry: rougher macrotexture grips more. Wet: macrotexture drains the film, a thicker
    film grips less. Icy: more ice and frost grips less.
    """
    if state.condition == "dry":
        return roughness
    if state.condition == "wet":
        return 0.5 * roughness + 0.5 * (1.0 - state.severity)
    return 1.0 - state.severity


def friction_value(cls: str, state: ConditionState, roughness: float,
                   rng: np.random.Generator | None) -> float:
    """Friction coefficient for a class, condition and macrotexture; scatter if rng given."""
    lo, hi = FRICTION[cls][state.condition]
    f = lo + (hi - lo) * friction_position(state, roughness)
    if rng is not None:
        f += float(rng.normal(0.0, FRICTION_SCATTER))
    return float(np.clip(f, lo, hi))
