"""`make-assets`: the demo world's ground tiles, rendered by the demo family.

VARIANTS tiles per (class, condition), each covering TILE_SIZE_M of ground at the training
pixel density (192 px per metre), rendered by the demo render family (never trained on)
from *test-split* spectra and the test photo pool, so a model's score on the demo world
is an out-of-family, out-of-sample estimate. Sand and tile have a single earthlib
surface each; their tiles cannot avoid training spectra and the manifest lists them
under `not_held_out`. The camera is the demo family's sensor and colour pipeline without
noise, blur, compression or shadow edges (the synthetic camera adds its own effects).
Variant v of a class shares texture layout, endmember spectra, light and exposure
across dry, wet and icy.

The unseen classes (char, paint, metal: never in any training split) get tiles too, so the
demo can lay ground no model has seen (`terraspec demo --unseen`) and score the daemon's
novelty on it. They are listed under `unseen_classes`; their tiles follow the trained ones
and use their own seeds, so adding them left every trained tile byte-identical.

Manifest (version 2): top level `version`, `cell_size_m`, `tile_size_m`, `tile_px`,
`variants`, `family`, `seed`, `spectra_split`, `not_held_out`, `wavelengths_nm`,
`classes`, `unseen_classes`, `tiles`; each tile `class`, `condition`, `variant`
(0..variants-1), `file` (`<class>_<condition>_<variant>.png`), `friction`, `spectrum`,
`meta` (the exposure it was rendered at: `exposure_s`, `analog_gain`, `digital_gain`,
`wb_gains` [r, g, b]; shared by the dry, wet and icy tiles of one variant, which one frame
would meter alike).
"""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from terraspec_train.aliases import Json
from terraspec_train.data import camera, conditions, light, splits, texture
from terraspec_train.data.families import BY_NAME, DEMO_FAMILY
from terraspec_train.data.patches import Patch, draw_light, render
from terraspec_train.data.spectra import TRAINED_CLASSES, UNSEEN_CLASSES, WAVELENGTHS_NM, load_library

MANIFEST_VERSION = 2
CELL_SIZE_M = 0.25
TILE_SIZE_M = 1.0
TILE_PX = int(round(TILE_SIZE_M * texture.PX_PER_M))  # 192
VARIANTS = 3
#: Roughness and severity ranges of the tiles; severity >= 1 - roughness keeps a wet
#: tile's friction at or below the dry one's in every class (friction_position).
ROUGHNESS = (0.5, 0.8)
SEVERITY = (0.5, 0.7)


def _tile(cls: str, cond: str, pools: dict[str, np.ndarray], split: str, tex: texture.Texture, rough: float,
          sev: float, lt: light.Illumination, cam: camera.CameraState, seed_key: list[int]) -> Patch:
    """One tile; the same seed key picks the same endmembers for every condition."""
    fam = BY_NAME[DEMO_FAMILY]
    state = conditions.draw_condition(cond, np.random.default_rng(seed_key + [7]), fam.wet_model, fam.ice_model)
    state = conditions.ConditionState(**{**state.__dict__, "severity": 0.0 if cond == "dry" else sev})
    return render(cls, copy.deepcopy(tex), pools, state, rough, lt, cam, fam, split,
                  np.random.default_rng(seed_key), None)


def _meta_json(m: camera.CameraMeta) -> Json:
    """A tile's camera metadata as the manifest stores it (what the synthetic camera reports)."""
    return {"exposure_s": float(f"{m.exposure_s:.6g}"), "analog_gain": float(f"{m.analog_gain:.6g}"),
            "digital_gain": float(f"{m.digital_gain:.6g}"), "wb_gains": [float(f"{g:.6g}") for g in m.wb_gains]}


def make_assets(out: Path, seed: int = 0, variants: int = VARIANTS) -> Json:
    """Write the tiles and assets/manifest.json; returns the manifest."""
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()
    sp = splits.split_library(load_library(), seed)
    fam, tiles = BY_NAME[DEMO_FAMILY], []
    # Trained classes from the test split's surfaces; unseen classes from theirs, on seeds
    # of their own (class index offset 100) so the trained tiles do not move.
    groups = [("test", list(TRAINED_CLASSES), 0), ("unseen", list(UNSEEN_CLASSES), 100)]
    for split, classes, offset in groups:
        pools = sp.pools[split]
        for ci, cls in enumerate(tqdm(classes, desc=f"make-assets ({split})", unit="class"), start=offset):
            for v in range(variants):
                rng = np.random.default_rng([seed, 99, ci, v])
                rough, sev = float(rng.uniform(*ROUGHNESS)), float(rng.uniform(*SEVERITY))
                tex = texture.make_texture(cls, rng, TILE_PX, TILE_PX, rough)
                # No shadow edge: it would repeat as stripes across a tiled ground.
                lt = dataclasses.replace(draw_light(fam, rng, pools), shadow=False)
                cam = camera.clean_camera(fam, WAVELENGTHS_NM, rng)
                for cond in conditions.CONDITIONS:
                    p = _tile(cls, cond, pools, split, tex, rough, sev, lt, cam, [seed, 98, ci, v])
                    name = f"{cls}_{cond}_{v}.png"
                    Image.fromarray(p.rgb).save(out / name, optimize=True)
                    tiles.append({"class": cls, "condition": cond, "variant": v, "file": name,
                                  "friction": round(p.friction, 4),
                                  "spectrum": [round(float(x), 5) for x in p.spectrum],
                                  "meta": _meta_json(p.meta)})
    m = {"version": MANIFEST_VERSION, "cell_size_m": CELL_SIZE_M, "tile_size_m": TILE_SIZE_M, "tile_px": TILE_PX,
         "variants": variants, "family": DEMO_FAMILY, "seed": seed, "spectra_split": "test",
         "not_held_out": [c for c in TRAINED_CLASSES if not sp.held_out[c]],
         "wavelengths_nm": WAVELENGTHS_NM.tolist(), "classes": list(TRAINED_CLASSES),
         "unseen_classes": list(UNSEEN_CLASSES), "tiles": tiles}
    (out / "manifest.json").write_text(json.dumps(m, indent=1) + "\n")
    size = sum(f.stat().st_size for f in out.iterdir()) / 1e6
    print(f"make-assets: {len(tiles)} tiles ({TILE_PX} px per {TILE_SIZE_M} m, family {DEMO_FAMILY}) -> {out} "
          f"({size:.1f} MB)")
    return m
