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
    values: np.ndarray = np.interp(wl, _ABS_NM, table)
    return values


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


def frost_spectrum(wl: np.ndarray, k: float = FROST_K) -> np.ndarray:
    """Albedo of a frost layer on wavelengths `wl` (`k`: grain-size exponent)."""
    albedo: np.ndarray = FROST_VIS * np.exp(-k * np.sqrt(_interp(_ICE_ABS, wl)))
    return albedo


#: Wetting models a family can use (the dataset's metadata names them).
WET_MODELS = ("lekner_dorf", "empirical", "film_random_n")
#: Icing models.
ICE_MODELS = ("glaze_frost", "frost_grains", "clear_ice")


@dataclass(frozen=True)
class ConditionState:
    """One drawn surface condition.

    Attributes:
        condition: "dry", "wet" or "icy".
        severity: 0 (barely) .. 1 (fully wet / iced); 0 for dry.
        thickness_mm: water or glaze ice thickness.
        frost_cover: fraction of the area under frost (icy only).
        model: the wetting or icing model (WET_MODELS / ICE_MODELS; "" for dry).
        n: refractive index of the film.
        darkening: (c0, c1) of the empirical darkening curve (empirical model only).
        frost_k: frost albedo exponent (grain size; see FROST_K).
        glare: specular sky reflection relative to flat water seen from above (viewing angle).
    """

    condition: str
    severity: float
    thickness_mm: float
    frost_cover: float
    model: str = ""
    n: float = 1.333
    darkening: tuple[float, float] = (0.0, 0.0)
    frost_k: float = FROST_K
    glare: float = 1.0


def condition_at(condition: str, severity: float) -> ConditionState:
    """The default models' film parameters at a given severity (ignored for dry)."""
    s = float(severity)
    if condition == "dry":
        return ConditionState("dry", 0.0, 0.0, 0.0)
    if condition == "wet":
        return ConditionState("wet", s, 0.2 + 1.8 * s, 0.0, "lekner_dorf")
    if condition == "icy":
        return ConditionState("icy", s, 0.5 + 2.5 * s, 0.15 + 0.6 * s, "glaze_frost", 1.31)
    raise ValueError(f"unknown condition {condition!r}")


def draw_condition(condition: str, rng: np.random.Generator, wet_model: str = "lekner_dorf",
                   ice_model: str = "glaze_frost") -> ConditionState:
    """Draw a condition's severity uniformly in [0, 1] and its model's own parameters.

    - lekner_dorf: n = 1.333, film 0.2-2 mm over 50-100 % of the area;
    - empirical: R_wet = R * exp(-s (c0 + c1 (lambda - 400) / 600)) * water absorption,
      c0 in 0.3-0.9, c1 in 0-0.4 (exponential darkening with moisture, Lobell & Asner
      2002, Remote Sens. Environ. 80:444), 60-100 % wetted;
    - film_random_n: n in 1.30-1.36 (dissolved salts, oil), film 0.1-3 mm, sky glare
      1-1.6x flat water's (Fresnel reflectance rises from 2 % at normal view to ~3.3 %
      at 50 deg);
    - glaze_frost: glaze 0.5-3 mm (n = 1.31) plus frost on 15-75 %;
    - frost_grains: thin glaze 0.2-1 mm, frost on 30-95 % with grain-size exponent 1.5-3.5;
    - clear_ice: glaze 1-5 mm with n in 1.30-1.32, frost on 0-30 %, ice glare 1-1.6x.
    """
    if condition == "dry":
        return condition_at("dry", 0.0)
    s = float(rng.uniform(0.0, 1.0))
    if condition == "wet":
        if wet_model == "lekner_dorf":
            return condition_at("wet", s)
        if wet_model == "empirical":
            return ConditionState("wet", s, 0.2 + 1.0 * s, 0.0, wet_model,
                                  darkening=(float(rng.uniform(0.3, 0.9)), float(rng.uniform(0.0, 0.4))))
        if wet_model == "film_random_n":
            return ConditionState("wet", s, 0.1 + 2.9 * s, 0.0, wet_model, float(rng.uniform(1.30, 1.36)),
                                  glare=float(rng.uniform(1.0, 1.6)))
        raise ValueError(f"unknown wetting model {wet_model!r}")
    if condition == "icy":
        if ice_model == "glaze_frost":
            return condition_at("icy", s)
        if ice_model == "frost_grains":
            return ConditionState("icy", s, 0.2 + 0.8 * s, 0.3 + 0.65 * s, ice_model, 1.31,
                                  frost_k=float(rng.uniform(1.5, 3.5)), glare=0.0)
        if ice_model == "clear_ice":
            return ConditionState("icy", s, 1.0 + 4.0 * s, 0.3 * s, ice_model, float(rng.uniform(1.30, 1.32)),
                                  glare=float(rng.uniform(1.0, 1.6)))
        raise ValueError(f"unknown icing model {ice_model!r}")
    raise ValueError(f"unknown condition {condition!r}")


def apply_condition(endmembers: np.ndarray, wl: np.ndarray, state: ConditionState) -> np.ndarray:
    """Transform endmember spectra [K, B] for the condition (frost is a separate endmember)."""
    if state.condition == "dry":
        return endmembers
    if state.condition == "wet":
        if state.model == "empirical":
            c0, c1 = state.darkening
            dark = np.exp(-state.severity * (c0 + c1 * (wl - 400.0) / 600.0))
            t2 = np.exp(-2 * DIFFUSE_PATH * _interp(_WATER_ABS, wl) * state.thickness_mm)
            cover = 0.6 + 0.4 * state.severity
            return (1 - cover) * endmembers + cover * endmembers * dark * t2
        return film(endmembers, wl, state.n, _WATER_ABS, state.thickness_mm, 0.5 + 0.5 * state.severity)
    return film(endmembers, wl, state.n, _ICE_ABS, state.thickness_mm, 1.0)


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
