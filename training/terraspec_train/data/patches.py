"""One labelled RGB patch: texture x spectra x condition x light x camera, per family."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terraspec_train.data import camera, conditions, light, texture
from terraspec_train.data.families import Family
from terraspec_train.data.pipeline import CameraMeta
from terraspec_train.data.spectra import WAVELENGTHS_NM

ENDMEMBER_GAIN_SD = 0.08  # natural brightness scatter of one material (moisture, packing)
FROST_OPACITY = 0.85  # frost is a thin, partly transparent crystal layer
FRESNEL_WATER = 0.02  # normal-incidence reflectance of water/ice: the sky's mirror image


@dataclass
class Patch:
    """A rendered patch and its labels.

    Attributes:
        rgb: uint8 [H, W, 3].
        spectrum: patch-mean reflectance [B] (what a spectrometer over it reads).
        friction: friction coefficient.
        roughness, severity: the hidden drivers of friction within its range.
        meta: what the camera reports about the shot.
        lux: illuminance on the ground (hidden; the camera does not know it).
    """

    rgb: np.ndarray
    spectrum: np.ndarray
    friction: float
    roughness: float
    severity: float
    meta: CameraMeta
    lux: float


def _endmembers(tex: texture.Texture, pools: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
    rows = []
    for src in tex.sources:
        pool = pools[src]
        gain = float(np.exp(rng.normal(0.0, ENDMEMBER_GAIN_SD)))
        rows.append(np.clip(pool[rng.integers(0, len(pool))] * gain, 0.0, 1.0))
    return np.stack(rows)


def _frost_layer(tex: texture.Texture, state: conditions.ConditionState, rng: np.random.Generator) -> None:
    """Add frost as an endmember covering about `frost_cover` of the area, in place."""
    _, h, w = tex.abundance.shape
    n = texture.noise(rng, h, w, rng.uniform(1, 5)) + 0.5 * texture.noise(rng, h, w, 0.5)
    thr = np.quantile(n, 1.0 - state.frost_cover)
    fm = FROST_OPACITY * (0.4 + 0.6 * state.severity) / (1.0 + np.exp(-(n - thr) * 3.0))
    tex.abundance = np.concatenate([tex.abundance * (1 - fm), fm[None]], 0)
    tex.height = tex.height + 0.5 * fm


def _shadow_mask(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    ang = rng.uniform(0, 2 * np.pi)
    yy, xx = np.mgrid[0:h, 0:w]
    d = (yy - h / 2) * np.sin(ang) + (xx - w / 2) * np.cos(ang) - rng.uniform(-0.3, 0.3) * h
    mask: np.ndarray = 1.0 / (1.0 + np.exp(-d / rng.uniform(0.5, 3.0)))
    return mask


def _jitter_abundance(tex: texture.Texture, mod: np.ndarray, sd: float, rng: np.random.Generator) -> None:
    """Shift endmember shares with the modulation pattern (colour variation made of real
    spectra, so the label stays the patch mean of what is shown), in place."""
    if sd <= 0 or tex.abundance.shape[0] < 2:
        return
    beta = rng.normal(0.0, sd, int(tex.abundance.shape[0]))
    a = tex.abundance * np.exp(beta[:, None, None] * mod[None])
    tex.abundance = a / np.maximum(a.sum(0, keepdims=True), 1e-12)


def _sheen(height: np.ndarray, state: conditions.ConditionState) -> np.ndarray:
    """Specular sky reflection of a water or ice film, in units of the sky's radiance.

    Water collects in the texture's depressions (smoother, more mirror-like there); the
    wetter, the higher it stands. `glare` scales it per wetting/icing model.
    """
    z = (height - height.mean()) / (height.std() + 1e-6)
    puddle = np.clip(-z - (1.5 - 2.0 * state.severity), 0.0, 1.5)
    sheen: np.ndarray = state.glare * (FRESNEL_WATER + 0.05 * puddle)
    return sheen


def scene_image(tex: texture.Texture, em: np.ndarray, lt: light.Illumination, sens: np.ndarray,
                state: conditions.ConditionState, rng: np.random.Generator, mod: np.ndarray, amp: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Linear sensor RGB [H, W, 3] of the textured surface (a perfect white under the full
    light has green 1) and that white's RGB [3]."""
    g = float((sens[:, 1] * lt.total()).sum())
    white = (sens * lt.total()[:, None]).sum(0) / g
    direct = (em @ (sens * lt.direct[:, None])) / g
    diffuse = (em @ (sens * lt.diffuse[:, None])) / g
    _, h, w = tex.abundance.shape
    lam = light.shading(tex.height, lt)
    lam_dir = np.clip((lam - lt.ambient) / max(1e-6, 1 - lt.ambient), 0, None)
    bright = 1.0 + amp * mod
    d_img = np.einsum("khw,kc->hwc", tex.abundance, direct) * ((1 - lt.ambient) * lam_dir * bright)[..., None]
    s_img = np.einsum("khw,kc->hwc", tex.abundance, diffuse) * (lt.ambient * bright)[..., None]
    if lt.shadow:
        m = _shadow_mask(h, w, rng)[..., None]
        d_img = d_img * (1 - m)
        s_img = s_img * (1 - m + m * lt.shadow_level / max(lt.ambient, 1e-3))
    img = d_img + s_img
    if state.condition in ("wet", "icy") and state.glare > 0:
        sky = (sens * lt.diffuse[:, None]).sum(0) / g * lt.ambient
        img = img + _sheen(tex.height, state)[..., None] * sky[None, None]
    return np.clip(img, 0.0, None), white


def render(cls: str, tex: texture.Texture, pools: dict[str, np.ndarray], state: conditions.ConditionState,
           roughness: float, lt: light.Illumination, cam: camera.CameraState, family: Family, split: str,
           rng: np.random.Generator, friction_rng: np.random.Generator | None) -> Patch:
    """Render a given texture under a condition, light and camera into a labelled patch."""
    wl = WAVELENGTHS_NM
    em = conditions.apply_condition(_endmembers(tex, pools, rng), wl, state)
    _, h, w = tex.abundance.shape
    mod = texture.modulation(family.texture_style, split, h, w, rng)
    _jitter_abundance(tex, mod, family.colour_jitter, rng)
    if state.condition == "icy":
        _frost_layer(tex, state, rng)
        em = np.concatenate([em, conditions.frost_spectrum(wl, state.frost_k)[None]], 0)
    spectrum = np.tensordot(tex.abundance.mean(axis=(1, 2)), em, axes=1)
    amp = float(rng.uniform(*family.modulation))
    scene, white = scene_image(tex, em, lt, cam.sensor.sens, state, rng, mod, amp)
    rgb, meta = camera.develop(scene, lt.lux, white, cam, family, rng)
    fr = conditions.friction_value(cls, state, roughness, friction_rng)
    return Patch(rgb, spectrum.astype(np.float32), fr, roughness, state.severity, meta, lt.lux)


def draw_light(family: Family, rng: np.random.Generator, pools: dict[str, np.ndarray]) -> light.Illumination:
    """A light of one of the family's kinds (shade borrows a canopy spectrum if the split has one)."""
    kinds = list(family.lights)
    kind = str(rng.choice(kinds, p=np.asarray([family.lights[k] for k in kinds])))
    canopy = pools.get("grass")
    c = canopy[rng.integers(0, len(canopy))] if canopy is not None and len(canopy) else None
    return light.draw_illumination(kind, WAVELENGTHS_NM, rng, c)


def make_patch(cls: str, condition: str, pools: dict[str, np.ndarray], family: Family, split: str,
               rng: np.random.Generator, size: int) -> Patch:
    """Draw everything at random from `family` and render one patch of size x size px."""
    roughness = float(rng.uniform(0.0, 1.0))
    tex = texture.make_texture(cls, rng, size, size, roughness, float(rng.uniform(*family.zoom)))
    state = conditions.draw_condition(condition, rng, family.wet_model, family.ice_model)
    lt = draw_light(family, rng, pools)
    cam = camera.draw_camera(family, WAVELENGTHS_NM, rng, size)
    return render(cls, tex, pools, state, roughness, lt, cam, family, split, rng, rng)
