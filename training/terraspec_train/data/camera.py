"""A family's camera: draw its per-shot state, expose a scene and develop the patch.

The scene comes in as linear camera RGB normalised so that a perfect white under the
full light has green = 1 (per-channel values follow the sensor's own sensitivities).
`develop` runs pipeline.py's steps in camera order and returns the uint8 patch with the
camera metadata (exposure time, gains, white-balance gains) a real camera would report.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from PIL import Image
from scipy import ndimage

from terraspec_train.data import pipeline, sensors
from terraspec_train.data.families import Family
from terraspec_train.data.pipeline import CameraMeta, srgb_encode  # noqa: F401  (re-exported)
from terraspec_train.data.texture import PX_PER_M


@lru_cache(maxsize=8)
def _fixed_sensor(kind: str, wl_key: tuple[float, ...]) -> sensors.Sensor:
    wl = np.asarray(wl_key)
    if kind == "nikon":
        return sensors.shipped("Nikon 5100 (NPL)", wl)
    if kind == "sigma":
        return sensors.shipped("Sigma SDMerill (NPL)", wl)
    if kind == "cie":
        return sensors.cie_camera(wl)
    raise ValueError(f"unknown sensor {kind!r}")


def sensor_for(family: Family, wl: np.ndarray, rng: np.random.Generator) -> sensors.Sensor:
    """The family's sensor (a fresh random one per shot for "smooth")."""
    if family.sensor == "smooth":
        return sensors.smooth_random(wl, rng)
    return _fixed_sensor(family.sensor, tuple(float(w) for w in wl))


def camera_rgb(refl: np.ndarray, illum: np.ndarray, sens: np.ndarray) -> np.ndarray:
    """White-balanced linear camera RGB [..., 3] of reflectances [..., B] under `illum`:
    a perfect white reflector maps to (1, 1, 1)."""
    s = sens * illum[:, None]
    rgb: np.ndarray = (refl @ s) / s.sum(axis=0)
    return rgb


@dataclass(frozen=True)
class CameraState:
    """Per-shot camera state drawn from a family."""

    sensor: sensors.Sensor
    wb_error: tuple[float, float, float]
    full_well: float
    read_noise: float
    blur_px: float
    vignette: float
    speed_m_s: float
    motion_angle: float
    contrast: float
    meter_error: float
    scene_reflectance: float
    jpeg_quality: int
    resample_px: int
    noise: bool = True
    colour_matrix: np.ndarray | None = None  # the shot's matrix (None: the sensor's fitted one)
    tone_params: pipeline.ToneParams | None = None  # the shot's curve (the `random` tone)
    sharpen: float = 0.0  # unsharp-mask amount after the tone curve


def _colour_matrix(ccm: np.ndarray, family: Family, rng: np.random.Generator) -> np.ndarray:
    """The fitted matrix, perturbed per shot (rows keep summing to 1, so white stays white)
    and its saturation scaled about the luminance axis."""
    jitter = np.eye(3) + rng.normal(0.0, family.ccm_jitter, (3, 3))
    jitter = jitter / jitter.sum(axis=1, keepdims=True)
    s = float(rng.uniform(*family.saturation))
    luma = np.asarray([0.2126, 0.7152, 0.0722])
    sat = s * np.eye(3) + (1 - s) * np.ones((3, 1)) * luma[None]
    out: np.ndarray = sat @ jitter @ ccm
    return out


def _randomised(c: CameraState, family: Family, rng: np.random.Generator) -> CameraState:
    """Per-shot pipeline draws of a randomising family (drawn after every other draw, so
    the fixed families' patches do not change)."""
    matrix = _colour_matrix(c.sensor.ccm, family, rng) if family.ccm_jitter > 0 else None
    params = pipeline.ToneParams.draw(rng, family.contrast) if family.tone == pipeline.RANDOM_TONE else None
    amount = float(rng.uniform(*family.sharpen)) if rng.random() < family.sharpen_prob else 0.0
    return replace(c, colour_matrix=matrix, tone_params=params, sharpen=amount)


def draw_camera(family: Family, wl: np.ndarray, rng: np.random.Generator, size: int) -> CameraState:
    """Draw a shot's camera state from `family`."""

    def u(r: tuple[float, float]) -> float:
        return float(rng.uniform(*r))

    jpeg_lo, jpeg_hi = family.jpeg_quality
    jpeg = int(rng.integers(jpeg_lo, jpeg_hi + 1)) if rng.random() < family.jpeg_prob else 0
    resample = int(rng.integers(14, size - 3)) if rng.random() < family.resample_prob else 0
    sensor = sensor_for(family, wl, rng)  # the generator's draws keep their order: sensor, white balance, ...
    wb_r, wb_g, wb_b = (float(v) for v in np.exp(rng.normal(0, family.wb_error, 3)))
    cam = CameraState(sensor, (wb_r, wb_g, wb_b),
                      u(family.full_well_e), u(family.read_noise_e), u(family.blur_px), u(family.vignette),
                      u(family.speed_m_s), float(rng.uniform(0, np.pi)), u(family.contrast),
                      float(np.exp(rng.normal(0, family.meter_sd))), float(rng.uniform(0.05, 0.35)), jpeg, resample)
    randomises = family.ccm_jitter > 0 or family.tone == pipeline.RANDOM_TONE or family.sharpen_prob > 0
    return _randomised(cam, family, rng) if randomises else cam


def clean_camera(family: Family, wl: np.ndarray, rng: np.random.Generator) -> CameraState:
    """The family's sensor and colour pipeline without noise, blur or compression (tiles:
    the synthetic camera adds its own sensor effects)."""
    c = draw_camera(family, wl, rng, 48)
    return CameraState(c.sensor, (1.0, 1.0, 1.0), 1e9, 0.0, 0.0, 0.0, 0.0, 0.0, c.contrast, 1.0, 0.18, 0, 0,
                       noise=False, colour_matrix=c.colour_matrix, tone_params=c.tone_params)


def _sensor_image(x: np.ndarray, cam: CameraState, family: Family, gain_e: float,
                  rng: np.random.Generator) -> np.ndarray:
    """Scene (white green = 1) -> digital numbers before gain: electrons / full well."""
    e = x * gain_e * cam.full_well
    if family.bayer:
        e = (e * pipeline.bayer_mask(*x.shape[:2])).sum(-1)
    if cam.noise:
        e = rng.poisson(np.clip(e, 0, None)) + rng.normal(0.0, cam.read_noise, e.shape)
    e = np.clip(e, 0, cam.full_well) / cam.full_well
    return pipeline.demosaic_bilinear(e) if family.bayer else e


def develop(scene: np.ndarray, lux: float, white: np.ndarray, cam: CameraState, family: Family,
            rng: np.random.Generator) -> tuple[np.ndarray, CameraMeta]:
    """Expose `scene` [H, W, 3] (white green = 1) lit at `lux`; `white` is the sensor's raw
    RGB of a perfect white under the light (green = 1). Returns (uint8 patch, metadata)."""
    h, w, _ = scene.shape
    x = scene
    if cam.vignette > 0:
        x = x * pipeline.vignette(h, w, cam.vignette, rng)[..., None]
    # A clean camera (tiles) meters the scene only, so dry, wet and icy tiles of one
    # ground share one exposure, as one frame would.
    patch_share = 0.5 if cam.noise else 0.0
    metered = (patch_share * float(x[..., 1].mean()) + (1 - patch_share) * cam.scene_reflectance) * cam.meter_error
    t, a, d = pipeline.auto_exposure(metered, lux, family.ae_target, family.t_max_s, family.gain_max)
    if cam.blur_px > 0.05:
        x = np.stack([ndimage.gaussian_filter(x[..., c], cam.blur_px, mode="wrap") for c in range(3)], -1)
    blur_len = cam.speed_m_s * t * PX_PER_M
    if blur_len > 1.0:
        x = pipeline.motion_blur(x, blur_len, cam.motion_angle)
    dn = _sensor_image(x, cam, family, pipeline.WELL_PER_LUX_S * lux * t, rng)
    dn = np.clip(dn * a, 0.0, 1.0) * d
    wb = (1.0 / white) * np.asarray(cam.wb_error)
    wb = wb / wb[1]
    matrix = cam.sensor.ccm if cam.colour_matrix is None else cam.colour_matrix
    lin = (dn * wb) @ matrix.T
    if cam.tone_params:
        shown = pipeline.random_tone(lin, cam.tone_params)
    else:
        shown = pipeline.tone(lin, family.tone, cam.contrast)
    if cam.sharpen > 0:
        shown = pipeline.sharpen(shown, cam.sharpen)
    img = Image.fromarray((shown * 255.0 + 0.5).astype(np.uint8))
    if cam.resample_px:
        img = pipeline.resample(img, cam.resample_px)
    if cam.jpeg_quality:
        img = pipeline.jpeg(img, cam.jpeg_quality)
    meta = CameraMeta(t, a, d, (float(wb[0]), float(wb[1]), float(wb[2])))
    return np.asarray(img, dtype=np.uint8), meta


__all__ = ["CameraMeta", "CameraState", "camera_rgb", "clean_camera", "develop", "draw_camera", "sensor_for",
           "srgb_encode"]
