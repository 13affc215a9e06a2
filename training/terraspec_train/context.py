"""Model contract v2's per-patch `context` input: what the camera reports about a shot.

The daemon computes the same vector from the frame header (docs/model-contract.md), so
every field is defined here exactly once and the Rust side implements these definitions:

- ``log2_exposure_rel`` = log2(exposure_s * analog_gain * digital_gain / R), R =
  ``terraspec.context_reference_exposure`` (seconds x gain, the training median);
- ``log2_wb_r`` = log2(wb_r / wb_g), ``log2_wb_b`` = log2(wb_b / wb_g);
- ``metadata_valid`` = 1 when the frame carried exposure metadata, else 0.

Without metadata every field is 0 (the flag included). ``frame_log2_luma`` (a whole-frame
statistic) is not shipped: see docs/training.md, "Context input".
"""

from __future__ import annotations

import math

import numpy as np

#: The context fields, in column order (`terraspec.context_fields`).
CONTEXT_FIELDS: tuple[str, ...] = ("log2_exposure_rel", "log2_wb_r", "log2_wb_b", "metadata_valid")
#: Every field name the contract knows (the daemon rejects others).
KNOWN_FIELDS: tuple[str, ...] = (*CONTEXT_FIELDS, "frame_log2_luma")
#: Share of training patches whose metadata is dropped (all fields 0), so a camera
#: without metadata still works.
DROP_PROB = 0.2


def context_vector(exposure_s: float, analog_gain: float, digital_gain: float,
                   wb_gains: tuple[float, float, float] | None, reference: float,
                   valid: bool = True) -> list[float]:
    """The context row for one frame's metadata (`valid=False`: no metadata, all 0)."""
    if not valid or wb_gains is None:
        return [0.0] * len(CONTEXT_FIELDS)
    r, g, b = (float(v) for v in wb_gains)
    return [math.log2(exposure_s * analog_gain * digital_gain / reference), math.log2(r / g), math.log2(b / g), 1.0]


def exposure_product(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """exposure_s * analog_gain * digital_gain per patch (seconds x gain)."""
    product: np.ndarray = arrays["exposure_s"].astype(np.float64) * arrays["analog_gain"] * arrays["digital_gain"]
    return product


def reference_exposure(train: dict[str, np.ndarray]) -> float:
    """R: the training split's median exposure product, rounded to 4 significant digits
    (1.0 for data without camera metadata, e.g. VAST)."""
    if "exposure_s" not in train:
        return 1.0
    med = float(np.median(exposure_product(train)))
    return float(f"{med:.4g}")


def context_arrays(arrays: dict[str, np.ndarray], reference: float,
                   valid: np.ndarray | bool = True) -> np.ndarray:
    """Context [N, K] float32 for a split's per-patch camera metadata.

    `valid` (bool or bool [N]): which patches carry metadata; rows without are all 0.
    Data without camera metadata (VAST) gives all-0 rows.
    """
    if "exposure_s" not in arrays:
        return np.zeros((len(arrays["label"]), len(CONTEXT_FIELDS)), np.float32)
    n = len(arrays["exposure_s"])
    wb = arrays["wb_gains"].astype(np.float64)
    out = np.stack([np.log2(exposure_product(arrays) / reference), np.log2(wb[:, 0] / wb[:, 1]),
                    np.log2(wb[:, 2] / wb[:, 1]), np.ones(n)], 1)
    ok = np.broadcast_to(np.asarray(valid, bool), (n,))
    return np.where(ok[:, None], out, 0.0).astype(np.float32)


def fixed_drop_mask(n: int, every: int = 5) -> np.ndarray:
    """Deterministic "metadata present" mask for validation: every `every`-th patch has none
    (the same 20 % share as training's random drop)."""
    present: np.ndarray = (np.arange(n) % every) != 0
    return present
