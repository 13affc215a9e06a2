"""The reference baselines and camera randomisation of data v3."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terraspec_train.data.camera import develop, draw_camera
from terraspec_train.data.families import AUGMENT_FAMILIES, BY_NAME, TRAINING_FAMILIES, family_index
from terraspec_train.data.generate import load_split, split_families
from terraspec_train.data.spectra import WAVELENGTHS_NM
from terraspec_train.hand_features import Baselines, features, patch_features


def test_hand_features_are_finite_and_tell_colour_and_texture_apart():
    rng = np.random.default_rng(0)
    flat = np.full((48, 48, 3), 120, np.uint8)
    noisy = np.clip(120 + rng.normal(0, 40, (48, 48, 3)), 0, 255).astype(np.uint8)
    red = flat.copy()
    red[..., 0] = 200
    f = features(np.stack([flat, noisy, red]))
    assert f.shape[0] == 3 and np.all(np.isfinite(f))
    assert not np.allclose(f[0], f[1]) and not np.allclose(f[0], f[2])
    assert patch_features(flat).shape == f.shape[1:]


def test_baselines_fit_and_score_on_the_tiny_dataset(tiny_data: Path):
    from terraspec_train.data.manifest import read_manifest

    man = read_manifest(tiny_data)
    train, test = load_split(tiny_data, "train"), load_split(tiny_data, "test")
    fitted = Baselines.fit(train, features(train["rgb"]))
    rep = fitted.score(test, features(test["rgb"]), man["classes"], man["conditions"])
    for name in ("hand_features_boosting", "oracle_true_spectrum"):
        r = rep[name]
        assert r["n"] == len(test["label"]) and 0 <= r["macro_f1"] <= 1 and 0 <= r["class_ece"] <= 1, (name, r)
    # The oracle reads the true spectrum: on the training patches it must do far better than chance.
    self_rep = fitted.score(train, features(train["rgb"]), man["classes"], man["conditions"])
    assert self_rep["oracle_true_spectrum"]["accuracy"] > 2.0 / len(man["classes"])


def test_camera_randomisation_renders_train_only_and_varies_its_pipeline_per_shot():
    assert split_families("train") == [*TRAINING_FAMILIES, *AUGMENT_FAMILIES]
    assert split_families("val") == list(TRAINING_FAMILIES) and split_families("test") == list(TRAINING_FAMILIES)
    fam = BY_NAME["random"]
    cams = [draw_camera(fam, WAVELENGTHS_NM, np.random.default_rng(i), 48) for i in range(6)]
    assert all(c.tone_params is not None and c.colour_matrix is not None for c in cams)
    assert len({round(c.tone_params.gamma, 6) for c in cams if c.tone_params}) == 6
    # A randomised colour matrix keeps white white (rows of the perturbation sum to one).
    matrix = cams[0].colour_matrix
    assert matrix is not None
    white = np.ones(3) @ np.linalg.inv(cams[0].sensor.ccm).T
    assert np.allclose(white @ matrix.T, np.ones(3), atol=1e-9)
    # The fixed families draw no pipeline randomisation (their data v2 patches are unchanged).
    fixed = draw_camera(BY_NAME["dslr"], WAVELENGTHS_NM, np.random.default_rng(0), 48)
    assert fixed.tone_params is None and fixed.colour_matrix is None and fixed.sharpen == 0.0
    scene = np.full((48, 48, 3), 0.3)
    a, _ = develop(scene, 20000.0, np.ones(3), cams[0], fam, np.random.default_rng(0))
    b, _ = develop(scene, 20000.0, np.ones(3), cams[1], fam, np.random.default_rng(0))
    assert a.dtype == np.uint8 and not np.array_equal(a, b)


def test_the_tiny_train_split_holds_randomised_patches(tiny_data: Path):
    tr = load_split(tiny_data, "train")
    assert family_index("random") in set(tr["family"].tolist())
    assert family_index("random") not in set(load_split(tiny_data, "val")["family"].tolist())
