"""Spectral library, conditions, light, camera pipeline, families and dataset generation."""

from __future__ import annotations

import numpy as np
import pytest

from terraspec_train.data import camera, conditions, light, pipeline, sensors
from terraspec_train.data.families import AUGMENT_FAMILIES, FAMILIES, TRAINING_FAMILIES, family_index
from terraspec_train.data.generate import CAMERA_KEYS, load_split, make_dataset
from terraspec_train.data.manifest import read_manifest
from terraspec_train.data.spectra import TRAINED_CLASSES, UNSEEN_CLASSES, WAVELENGTHS_NM, load_library

WL = WAVELENGTHS_NM


def test_library_grid_classes_and_provenance():
    lib = load_library()
    assert WL[0] == 400 and WL[-1] == 1000 and WL.size == 61
    for cls in [*TRAINED_CLASSES, *UNSEEN_CLASSES]:
        s = lib.spectra[cls]
        assert s.shape[1] == 61 and len(s) >= 10 and len(lib.groups[cls]) == len(s)
        assert s.min() >= 0 and s.max() <= 1
    # Every soil spectrum earthlib has is used; only PROSAIL canopies are simulated.
    assert len(lib.spectra["soil"]) > 4000 and lib.simulated["grass"].all()
    assert not any(lib.simulated[c].any() for c in TRAINED_CLASSES if c != "grass")
    # Repeat readings of one surface share a group: sand and tile are one surface each.
    assert len(set(lib.groups["sand"])) == 1 and len(set(lib.groups["tile"])) == 1
    g, a = lib.spectra["grass"].mean(0), lib.spectra["asphalt"].mean(0)
    assert g[WL == 800] > 3 * g[WL == 670]
    assert a[WL == 800] < 1.5 * a[WL == 670]


def test_wet_models_darken_and_absorb_at_970():
    r = np.full((1, WL.size), 0.4)
    i800, i970 = np.flatnonzero(WL == 800)[0], np.flatnonzero(WL == 970)[0]
    rng = np.random.default_rng(0)
    for model in conditions.WET_MODELS:
        st = conditions.draw_condition("wet", rng, wet_model=model)
        st = conditions.ConditionState(**{**st.__dict__, "severity": 1.0, "thickness_mm": 2.0})
        wet = conditions.apply_condition(r, WL, st)[0]
        assert np.all(wet < r[0]), model
        assert wet[i970] < wet[i800] - 0.005, model


def test_icing_models_have_their_own_parameters():
    rng = np.random.default_rng(1)
    states = {m: conditions.draw_condition("icy", rng, ice_model=m) for m in conditions.ICE_MODELS}
    assert states["frost_grains"].frost_k != conditions.FROST_K and states["frost_grains"].glare == 0
    assert states["clear_ice"].glare >= 1 and states["clear_ice"].frost_cover <= 0.3
    with pytest.raises(ValueError):
        conditions.draw_condition("icy", rng, ice_model="slush")


def test_frost_bright_in_visible_absorbing_in_nir():
    f = conditions.frost_spectrum(WL)
    assert f[WL == 500] > 0.9
    assert f[WL == 1000] < f[WL == 800] < f[WL == 500]
    assert conditions.frost_spectrum(WL, 3.5)[-1] < f[-1]  # coarser grains absorb more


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
    sens = sensors.shipped("Nikon 5100 (NPL)", WL).sens
    rgb = camera.camera_rgb(np.ones(WL.size), light.daylight(cct, WL), sens)
    np.testing.assert_allclose(rgb, 1.0, atol=1e-9)


def test_daylight_is_bluer_at_high_cct_and_blackbody_redder():
    warm, cool = light.daylight(4000, WL), light.daylight(10000, WL)
    assert cool[WL == 450] / cool[WL == 650] > warm[WL == 450] / warm[WL == 650]
    bb = light.blackbody(3000, WL)
    assert bb[WL == 450] / bb[WL == 650] < warm[WL == 450] / warm[WL == 650]
    led = light.table_light("LED-B3", WL)
    assert led[WL == 900] == 0 and led[WL == 560] == pytest.approx(1.0)


def test_srgb_encode_known_values():
    np.testing.assert_allclose(camera.srgb_encode(np.array([0.0, 0.0031308, 0.18, 1.0])),
                               [0.0, 0.04045, 0.4614, 1.0], atol=2e-4)


@pytest.mark.parametrize("make", [lambda: sensors.shipped("Nikon 5100 (NPL)", WL),
                                  lambda: sensors.shipped("Sigma SDMerill (NPL)", WL),
                                  lambda: sensors.cie_camera(WL),
                                  lambda: sensors.smooth_random(WL, np.random.default_rng(5))])
def test_colour_matrices_keep_white_and_grey(make):
    s = make()
    np.testing.assert_allclose(s.ccm @ np.ones(3), 1.0, atol=1e-9)
    assert np.all(np.diag(s.ccm) > 0.5)


def test_smooth_sensitivities_are_random_and_peak_in_order():
    a, b = (sensors.smooth_random(WL, np.random.default_rng(k)).sens for k in (0, 1))
    assert not np.allclose(a, b)
    peaks = WL[a.argmax(0)]
    assert peaks[0] > peaks[1] > peaks[2]  # R, G, B


def test_demosaic_recovers_a_flat_image():
    flat = np.ones((8, 8, 3)) * [0.2, 0.5, 0.8]
    mosaic = (flat * pipeline.bayer_mask(8, 8)).sum(-1)
    np.testing.assert_allclose(pipeline.demosaic_bilinear(mosaic)[2:-2, 2:-2], flat[2:-2, 2:-2], atol=1e-12)


def test_auto_exposure_prefers_time_then_gain():
    t_sun, a_sun, d_sun = pipeline.auto_exposure(0.18, 60e3, 0.18, 1 / 30, 16)
    t_dim, a_dim, d_dim = pipeline.auto_exposure(0.18, 10, 0.18, 1 / 30, 16)
    assert t_sun < 1e-3 and a_sun == 1 and d_sun == pytest.approx(1)
    assert t_dim == pytest.approx(1 / 30) and a_dim == 16 and d_dim > 1
    # The product always reaches the target.
    for t, a, d, lux in ((t_sun, a_sun, d_sun, 60e3), (t_dim, a_dim, d_dim, 10)):
        assert t * a * d * pipeline.WELL_PER_LUX_S * lux * 0.18 == pytest.approx(0.18)


def test_at_least_three_training_families_that_differ():
    fams = {f.name: f for f in FAMILIES}
    assert len(TRAINING_FAMILIES) >= 3 and "demo" in fams and "demo" not in TRAINING_FAMILIES
    train = [fams[n] for n in TRAINING_FAMILIES]
    for attr in ("sensor", "tone", "wet_model", "ice_model", "texture_style"):
        assert len({getattr(f, attr) for f in train}) == len(train), attr


def test_dataset_deterministic_and_labelled(tiny_data, tmp_path):
    m = read_manifest(tiny_data)
    again = make_dataset(tmp_path / "again", seed=3, sizes=m["sizes"])
    assert again["hash"] == m["hash"]
    other = make_dataset(tmp_path / "other", seed=4, sizes=m["sizes"])
    assert other["hash"] != m["hash"]
    tr = load_split(tiny_data, "train")
    assert tr["rgb"].shape == (72, 48, 48, 3) and tr["rgb"].dtype == np.uint8
    assert tr["spectrum"].shape == (72, 61) and 0 <= tr["spectrum"].min() and tr["spectrum"].max() <= 1
    assert set(tr["label"].tolist()) == set(range(len(TRAINED_CLASSES)))
    assert set(tr["condition"].tolist()) == {0, 1, 2}
    assert set(tr["family"].tolist()) == {family_index(f) for f in (*TRAINING_FAMILIES, *AUGMENT_FAMILIES)}
    for k in CAMERA_KEYS:
        assert np.all(np.isfinite(tr[k])) and np.all(tr[k] > 0), k
    assert tr["wb_gains"].shape == (72, 3) and np.allclose(tr["wb_gains"][:, 1], 1.0)
    # Dim light -> longer exposure or more gain (auto-exposure from scene irradiance).
    total = tr["exposure_s"] * tr["analog_gain"] * tr["digital_gain"]
    assert np.corrcoef(np.log(total), np.log(tr["lux"]))[0, 1] < -0.8
    assert len(m["class_prototypes"]) == len(TRAINED_CLASSES)
    assert set(m["families"]) == {f.name for f in FAMILIES} and m["demo_family"] == "demo"
    un = load_split(tiny_data, "unseen")
    assert set(un["label"].tolist()) == set(range(len(UNSEEN_CLASSES)))
    demo = load_split(tiny_data, "demo")
    assert set(demo["family"].tolist()) == {family_index("demo")}


def test_manifest_records_surfaces_and_simulated_spectra(tiny_data):
    m = read_manifest(tiny_data)
    assert m["held_out"]["sand"] is False and m["held_out"]["tile"] is False
    assert m["held_out"]["asphalt"] is True
    for c in TRAINED_CLASSES:
        assert m["surfaces"][c]["train"] >= 1 and m["surfaces"][c]["test"] >= 1
    assert m["simulated_spectra"]["grass"] == 2000 and m["simulated_spectra"]["asphalt"] == 0
    assert all(v["ok"] for v in m["leakage"].values())
