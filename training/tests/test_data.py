"""Spectral library, splits, conditions, light, camera and dataset generation."""

from __future__ import annotations

import numpy as np
import pytest

from terraspec_train.data import camera, conditions, light
from terraspec_train.data.generate import load_split, make_dataset
from terraspec_train.data.manifest import read_manifest
from terraspec_train.data.spectra import TRAINED_CLASSES, UNSEEN_CLASSES, WAVELENGTHS_NM, load_library
from terraspec_train.data.splits import split_pools

WL = WAVELENGTHS_NM


def test_library_grid_and_classes():
    lib = load_library(0)
    assert WL[0] == 400 and WL[-1] == 1000 and WL.size == 61
    for cls in [*TRAINED_CLASSES, *UNSEEN_CLASSES]:
        s = lib.spectra[cls]
        assert s.shape[1] == 61 and len(s) >= 10
        assert s.min() >= 0 and s.max() <= 1
    # Vegetation's red edge: NIR far above red, unlike asphalt.
    g, a = lib.spectra["grass"].mean(0), lib.spectra["asphalt"].mean(0)
    assert g[WL == 800] > 3 * g[WL == 670]
    assert a[WL == 800] < 1.5 * a[WL == 670]


def test_splits_share_no_spectrum():
    _, names = split_pools(load_library(0), 0)
    for cls in TRAINED_CLASSES:
        sets = [set(names[s][cls]) for s in ("train", "val", "test")]
        assert all(sets)
        assert not (sets[0] & sets[1]) and not (sets[0] & sets[2]) and not (sets[1] & sets[2])
    assert set(names["unseen"]) == set(UNSEEN_CLASSES)


def test_wet_darkens_and_absorbs_at_970():
    r = np.full((1, WL.size), 0.4)
    wet = conditions.apply_condition(r, WL, conditions.condition_at("wet", 1.0))[0]
    assert np.all(wet < r[0])
    i800, i970 = np.flatnonzero(WL == 800)[0], np.flatnonzero(WL == 970)[0]
    assert wet[i970] < wet[i800] - 0.01


def test_frost_bright_in_visible_absorbing_in_nir():
    f = conditions.frost_spectrum(WL)
    assert f[WL == 500] > 0.9
    assert f[WL == 1000] < f[WL == 800] < f[WL == 500]


@pytest.mark.parametrize("cls", list(conditions.FRICTION))
def test_friction_ordered_and_in_range(cls):
    rng = np.random.default_rng(0)
    means = {}
    for cond in conditions.CONDITIONS:
        lo, hi = conditions.FRICTION[cls][cond]
        vals = [conditions.friction_value(cls, conditions.draw_condition(cond, rng), rng.random(), rng)
                for _ in range(50)]
        assert lo <= min(vals) and max(vals) <= hi
        means[cond] = np.mean(vals)
    assert means["icy"] < min(means["wet"], means["dry"])
    table = conditions.FRICTION[cls]
    assert table["icy"][1] < table["wet"][0]
    assert sum(table["wet"]) <= sum(table["dry"])


def test_friction_falls_with_severity():
    light_ice = conditions.friction_value("asphalt", conditions.condition_at("icy", 0.1), 0.5, None)
    heavy_ice = conditions.friction_value("asphalt", conditions.condition_at("icy", 0.9), 0.5, None)
    assert heavy_ice < light_ice


@pytest.mark.parametrize("cct", [4000.0, 6500.0, 12000.0])
def test_white_balanced_white_is_one(cct):
    rgb = camera.camera_rgb(np.ones(WL.size), light.daylight(cct, WL), WL)
    np.testing.assert_allclose(rgb, 1.0, atol=1e-9)


def test_daylight_is_bluer_at_high_cct():
    warm, cool = light.daylight(4000, WL), light.daylight(10000, WL)
    assert cool[WL == 450] / cool[WL == 650] > warm[WL == 450] / warm[WL == 650]


def test_srgb_encode_known_values():
    np.testing.assert_allclose(camera.srgb_encode(np.array([0.0, 0.0031308, 0.18, 1.0])),
                               [0.0, 0.04045, 0.4614, 1.0], atol=2e-4)


def test_dataset_deterministic_and_labelled(tiny_data, tmp_path):
    m = read_manifest(tiny_data)
    again = make_dataset(tmp_path / "again", seed=3, sizes=m["sizes"])
    assert again["hash"] == m["hash"]
    other = make_dataset(tmp_path / "other", seed=4, sizes=m["sizes"])
    assert other["hash"] != m["hash"]
    tr = load_split(tiny_data, "train")
    assert tr["rgb"].shape == (48, 48, 48, 3) and tr["rgb"].dtype == np.uint8
    assert tr["spectrum"].shape == (48, 61) and 0 <= tr["spectrum"].min() and tr["spectrum"].max() <= 1
    assert set(tr["label"].tolist()) == set(range(len(TRAINED_CLASSES)))
    assert set(tr["condition"].tolist()) == {0, 1, 2}
    assert len(m["class_prototypes"]) == len(TRAINED_CLASSES)
    un = load_split(tiny_data, "unseen")
    assert set(un["label"].tolist()) == set(range(len(UNSEEN_CLASSES)))
