"""`make-assets`: ground tiles per (class, condition) for the synthetic camera.

Each tile covers TILE_SIZE_M of ground at the training pixel density (48 px per 0.25 m
cell -> 192 px per metre) and is rendered by the same texture/spectral/camera code as
the training patches, under reference noon daylight with a clean camera (the synthetic
camera adds its own perspective, noise and blur). The dry, wet and icy tiles of a class
share one texture layout and endmember spectra; only the condition transform differs.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from terraspec_train.data import camera, conditions, light, splits, texture
from terraspec_train.data.patches import render
from terraspec_train.data.spectra import TRAINED_CLASSES, WAVELENGTHS_NM, load_library

CELL_SIZE_M = 0.25
TILE_SIZE_M = 1.0
TILE_PX = int(round(TILE_SIZE_M * texture.PX_PER_M))  # 192
ROUGHNESS = 0.5  # mid macrotexture
SEVERITY = 0.6  # a clearly wet / iced surface


def make_assets(out: Path, seed: int = 0) -> dict:
    """Write one PNG per (class, condition) and assets/manifest.json; returns the manifest."""
    out.mkdir(parents=True, exist_ok=True)
    pools = splits.split_pools(load_library(seed), seed)[0]["train"]
    tiles = []
    for ci, cls in enumerate(tqdm(list(TRAINED_CLASSES), desc="make-assets", unit="class")):
        tex = texture.make_texture(cls, np.random.default_rng([seed, 99, ci]), TILE_PX, TILE_PX, ROUGHNESS)
        for cond in conditions.CONDITIONS:
            state = conditions.condition_at(cond, SEVERITY)
            # The same render seed per class picks the same endmember spectra for every condition.
            p = render(cls, copy.deepcopy(tex), pools, state, ROUGHNESS, light.reference_lighting(),
                       camera.reference_camera(), np.random.default_rng([seed, 98, ci]), None)
            name = f"{cls}_{cond}.png"
            Image.fromarray(p.rgb).save(out / name, optimize=True)
            tiles.append({"class": cls, "condition": cond, "file": name, "friction": round(p.friction, 4),
                          "spectrum": [round(float(v), 5) for v in p.spectrum]})
    m = {"version": 1, "cell_size_m": CELL_SIZE_M, "tile_size_m": TILE_SIZE_M, "tile_px": TILE_PX,
         "wavelengths_nm": WAVELENGTHS_NM.tolist(), "classes": list(TRAINED_CLASSES), "tiles": tiles}
    (out / "manifest.json").write_text(json.dumps(m, indent=1) + "\n")
    size = sum(f.stat().st_size for f in out.iterdir()) / 1e6
    print(f"make-assets: {len(tiles)} tiles ({TILE_PX} px per {TILE_SIZE_M} m) -> {out} ({size:.1f} MB)")
    return m
