"""Render families: fixed, named combinations of camera, colour pipeline, optics, light,
texture style and wetting/icing model.

A family stands for one kind of camera in one kind of world. They are fixed here, before
model v2 trains, so that the leave-one-family-out score (a model trained without family
F, scored on F) means what it says: how the model does under a camera and world it never
saw. `demo` is never trained on; the demo world (`assets/`) is rendered by it.

`random` (data v3) is camera randomisation, not a camera: every shot draws its own smooth
spectral sensitivities, a perturbed colour matrix, a parametric tone curve (pipeline.
random_tone), a large white-balance error, sharpening and JPEG. It renders training
patches only (AUGMENT_FAMILIES), is never held out or scored, and is generic: no part of
it is fitted to the demo family, which stays out of training.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from terraspec_train.aliases import Json


@dataclass(frozen=True)
class Family:
    """One render family. Ranges are (lo, hi), drawn uniformly per patch.

    Attributes:
        name: the family's name (stored per patch as an index into FAMILIES).
        sensor: "nikon", "sigma" (colour-science's NPL sets), "cie" (CIE 1931 observer
            camera) or "smooth" (random smooth sensitivities drawn per patch).
        bayer: RGGB mosaic + bilinear demosaic (False: three-layer / three-chip sensor).
        tone: tone curve (pipeline.TONES, or pipeline.RANDOM_TONE: a parametric curve per
            shot); contrast: its S-curve strength range.
        lights: light kind -> probability (light.KINDS).
        wet_model, ice_model: conditions.WET_MODELS / ICE_MODELS entries.
        texture_style: brightness modulation: "photo" (the split's photo pool), "fbm"
            (fractal noise) or "ridged" (ridged noise); modulation: its amplitude range.
        zoom: scale of the texture layout (1 = the generators' own scale).
        colour_jitter: sd of the per-endmember abundance shift driven by the modulation.
        vignette, blur_px: vignetting strength and lens blur sd ranges.
        speed_m_s: camera speed range (motion blur = speed * exposure time).
        wb_error: sd of the white-balance estimate error per channel (log).
        full_well_e, read_noise_e: sensor full well and read noise ranges (electrons).
        t_max_s, gain_max: auto-exposure limits; ae_target: metered level; meter_sd: its
            log error.
        jpeg_prob, jpeg_quality: JPEG chance and quality range; resample_prob: chance of
            the daemon's down/up-sampling.
        ccm_jitter: sd of the per-shot colour-matrix perturbation (0: the fitted matrix).
        saturation: range of the per-shot saturation scale applied with it.
        sharpen_prob, sharpen: chance and amount range of an unsharp mask after the tone curve.
    """

    name: str
    sensor: str
    bayer: bool
    tone: str
    contrast: tuple[float, float]
    lights: dict[str, float]
    wet_model: str
    ice_model: str
    texture_style: str
    modulation: tuple[float, float]
    zoom: tuple[float, float]
    colour_jitter: float
    vignette: tuple[float, float]
    blur_px: tuple[float, float]
    speed_m_s: tuple[float, float]
    wb_error: float
    full_well_e: tuple[float, float]
    read_noise_e: tuple[float, float]
    t_max_s: float
    gain_max: float
    ae_target: float
    meter_sd: float
    jpeg_prob: float
    jpeg_quality: tuple[int, int]
    resample_prob: float
    ccm_jitter: float = 0.0
    saturation: tuple[float, float] = (1.0, 1.0)
    sharpen_prob: float = 0.0
    sharpen: tuple[float, float] = (0.0, 0.0)

    def describe(self) -> Json:
        """The family's parameters as plain JSON (for the dataset manifest)."""
        return asdict(self)


FAMILIES: tuple[Family, ...] = (
    Family("dslr", sensor="nikon", bayer=True, tone="srgb", contrast=(0.0, 0.0),
           lights={"sun": 0.45, "overcast": 0.3, "low_sun": 0.15, "shade": 0.1},
           wet_model="lekner_dorf", ice_model="glaze_frost", texture_style="photo",
           modulation=(0.05, 0.2), zoom=(1.0, 1.0), colour_jitter=0.3, vignette=(0.0, 0.2),
           blur_px=(0.0, 0.8), speed_m_s=(0.0, 0.0), wb_error=0.04, full_well_e=(8000, 30000),
           read_noise_e=(2, 6), t_max_s=1 / 60, gain_max=16.0, ae_target=0.18, meter_sd=0.15,
           jpeg_prob=0.7, jpeg_quality=(60, 95), resample_prob=0.6),
    Family("cie", sensor="cie", bayer=False, tone="gamma_s_curve", contrast=(0.1, 0.4),
           lights={"low_sun": 0.3, "overcast": 0.3, "shade": 0.25, "fluorescent": 0.15},
           wet_model="empirical", ice_model="frost_grains", texture_style="fbm",
           modulation=(0.05, 0.3), zoom=(0.7, 1.0), colour_jitter=0.6, vignette=(0.0, 0.3),
           blur_px=(0.3, 1.2), speed_m_s=(0.0, 1.0), wb_error=0.08, full_well_e=(4000, 15000),
           read_noise_e=(3, 10), t_max_s=1 / 30, gain_max=32.0, ae_target=0.22, meter_sd=0.25,
           jpeg_prob=0.9, jpeg_quality=(40, 90), resample_prob=0.6),
    Family("smooth", sensor="smooth", bayer=True, tone="reinhard", contrast=(0.0, 0.0),
           lights={"led": 0.35, "sun": 0.25, "overcast": 0.2, "shade": 0.2},
           wet_model="film_random_n", ice_model="clear_ice", texture_style="ridged",
           modulation=(0.1, 0.35), zoom=(1.0, 1.5), colour_jitter=0.4, vignette=(0.1, 0.45),
           blur_px=(0.0, 1.0), speed_m_s=(0.0, 1.5), wb_error=0.1, full_well_e=(3000, 10000),
           read_noise_e=(3, 12), t_max_s=1 / 30, gain_max=64.0, ae_target=0.15, meter_sd=0.3,
           jpeg_prob=1.0, jpeg_quality=(30, 85), resample_prob=0.6),
    Family("demo", sensor="sigma", bayer=False, tone="aces", contrast=(0.0, 0.0),
           lights={"sun": 0.4, "overcast": 0.25, "low_sun": 0.15, "led": 0.1, "shade": 0.1},
           wet_model="film_random_n", ice_model="glaze_frost", texture_style="photo",
           modulation=(0.05, 0.25), zoom=(0.8, 1.25), colour_jitter=0.4, vignette=(0.0, 0.3),
           blur_px=(0.0, 1.0), speed_m_s=(0.0, 0.8), wb_error=0.06, full_well_e=(6000, 20000),
           read_noise_e=(2, 8), t_max_s=1 / 60, gain_max=25.0, ae_target=0.2, meter_sd=0.2,
           jpeg_prob=0.8, jpeg_quality=(50, 92), resample_prob=0.6),
    Family("random", sensor="smooth", bayer=True, tone="random", contrast=(-0.1, 0.4),
           lights={"sun": 0.2, "overcast": 0.2, "low_sun": 0.15, "shade": 0.15, "led": 0.15,
                   "fluorescent": 0.15},
           wet_model="empirical", ice_model="frost_grains", texture_style="fbm",
           modulation=(0.05, 0.35), zoom=(0.7, 1.5), colour_jitter=0.5, vignette=(0.0, 0.45),
           blur_px=(0.0, 1.2), speed_m_s=(0.0, 1.5), wb_error=0.15, full_well_e=(3000, 30000),
           read_noise_e=(2, 12), t_max_s=1 / 30, gain_max=64.0, ae_target=0.18, meter_sd=0.3,
           jpeg_prob=0.8, jpeg_quality=(30, 95), resample_prob=0.6, ccm_jitter=0.08,
           saturation=(0.7, 1.3), sharpen_prob=0.5, sharpen=(0.2, 1.5)),
)
BY_NAME: dict[str, Family] = {f.name: f for f in FAMILIES}
#: Families that training may use; `demo` renders the demo world and is never trained on.
TRAINING_FAMILIES: tuple[str, ...] = ("dslr", "cie", "smooth")
DEMO_FAMILY = "demo"
#: Families that render training patches only (never val, test or a leave-one-family-out
#: fold): camera randomisation.
AUGMENT_FAMILIES: tuple[str, ...] = ("random",)


def family_index(name: str) -> int:
    """Index of a family in FAMILIES (the per-patch `family` array holds it)."""
    return [f.name for f in FAMILIES].index(name)
