"""One labelled RGB patch: texture x spectra x condition x light x camera."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terraspec_train.data import camera, conditions, light, texture
from terraspec_train.data.spectra import WAVELENGTHS_NM

PHOTO_AMPLITUDE = (0.05, 0.2)  # sd of the texture-photo brightness modulation
ENDMEMBER_GAIN_SD = 0.08  # natural brightness scatter of one material (moisture, packing)
FROST_OPACITY = 0.85  # frost is a thin, partly transparent crystal layer


@dataclass
class Patch:
    """A rendered patch and its labels.

    Attributes:
        rgb: uint8 [H, W, 3].
        spectrum: patch-mean reflectance [B] (what a spectrometer over it reads).
        friction: friction coefficient.
        roughness, severity: the hidden drivers of friction within its range.
    """

    rgb: np.ndarray
    spectrum: np.ndarray
    friction: float
    roughness: float
    severity: float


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
    return 1.0 / (1.0 + np.exp(-d / rng.uniform(0.5, 3.0)))


def _linear_image(tex: texture.Texture, em: np.ndarray, lt: light.Lighting,
                  rng: np.random.Generator, photo_amp: float) -> np.ndarray:
    """White-balanced linear RGB [H, W, 3] of the textured surface."""
    wl = WAVELENGTHS_NM
    direct = light.daylight(lt.cct, wl)
    sens = camera.sensitivities(wl)
    white = (sens * direct[:, None]).sum(0)
    _, h, w = tex.abundance.shape
    shade = light.shading(tex.height, lt)
    if tex.photo is not None:
        shade = shade * (1.0 + photo_amp * texture.photo_modulation(tex.photo, h, w, rng))
    rgb_k = (em @ (sens * direct[:, None])) / white
    img = np.einsum("khw,kc->hwc", tex.abundance, rgb_k) * shade[..., None]
    if lt.shadow:
        sky = light.daylight(lt.shadow_cct, wl)
        sky_rgb = (em @ (sens * sky[:, None])) / white * lt.shadow_level
        shadowed = np.einsum("khw,kc->hwc", tex.abundance, sky_rgb)
        m = _shadow_mask(h, w, rng)[..., None]
        img = (1 - m) * img + m * shadowed
    return np.clip(img, 0.0, None)


def _sheen(height: np.ndarray, severity: float, ambient: float) -> np.ndarray:
    """Specular sky reflection of a water film, in reflectance units of the ground's light.

    A camera looking down sees the sky mirrored: Fresnel ~2 % of sky radiance, and the
    sky is the `ambient` share of the light. Water collects in the texture's depressions
    (smoother, more mirror-like there); the wetter, the higher it stands.
    """
    z = (height - height.mean()) / (height.std() + 1e-6)
    puddle = np.clip(-z - (1.5 - 2.0 * severity), 0.0, 1.5)
    return (ambient * (0.02 + 0.05 * puddle))[..., None]


def render(cls: str, tex: texture.Texture, pools: dict[str, np.ndarray],
           state: conditions.ConditionState, roughness: float, lt: light.Lighting,
           cam: camera.CameraState, rng: np.random.Generator, friction_rng: np.random.Generator | None
           ) -> Patch:
    """Render a given texture under a condition, light and camera into a labelled patch."""
    wl = WAVELENGTHS_NM
    em = conditions.apply_condition(_endmembers(tex, pools, rng), wl, state)
    if state.condition == "icy":
        _frost_layer(tex, state, rng)
        em = np.concatenate([em, conditions.frost_spectrum(wl)[None]], 0)
    spectrum = np.tensordot(tex.abundance.mean(axis=(1, 2)), em, axes=1)
    photo_amp = float(rng.uniform(*PHOTO_AMPLITUDE))
    lin = _linear_image(tex, em, lt, rng, photo_amp)
    if state.condition == "wet":
        lin = lin + _sheen(tex.height, state.severity, lt.ambient)
    rgb = camera.develop(lin, cam, rng)
    fr = conditions.friction_value(cls, state, roughness, friction_rng)
    return Patch(rgb, spectrum.astype(np.float32), fr, roughness, state.severity)


def make_patch(cls: str, condition: str, pools: dict[str, np.ndarray], rng: np.random.Generator,
               size: int) -> Patch:
    """Draw everything at random and render one training patch of size x size px."""
    roughness = float(rng.uniform(0.0, 1.0))
    tex = texture.make_texture(cls, rng, size, size, roughness)
    state = conditions.draw_condition(condition, rng)
    return render(cls, tex, pools, state, roughness, light.draw_lighting(rng),
                  camera.draw_camera(rng, size), rng, rng)
