"""Context from camera metadata, validation statistics (variance calibration, novelty)
and importing an exported ONNX model back into a checkpoint."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from terraspec_train import calibrate
from terraspec_train.context import CONTEXT_FIELDS, context_arrays, context_vector, fixed_drop_mask, reference_exposure
from terraspec_train.export import to_onnx
from terraspec_train.model import build_model
from terraspec_train.onnx_import import import_onnx


def test_context_fields_are_the_contract_names():
    assert CONTEXT_FIELDS == ("log2_exposure_rel", "log2_wb_r", "log2_wb_b", "metadata_valid")


def test_known_metadata_gives_the_expected_vector():
    # 1/500 s at analog gain 2 and digital gain 1.5 = 0.006 s x gain, twice R = 0.003.
    v = context_vector(1 / 500, 2.0, 1.5, (2.0, 1.0, 1.6), reference=0.003)
    assert v == pytest.approx([1.0, 1.0, math.log2(1.6), 1.0])
    # White balance is taken relative to green, whatever green's own gain.
    assert context_vector(0.003, 1.0, 1.0, (1.0, 2.0, 4.0), 0.003) == pytest.approx([0.0, -1.0, 1.0, 1.0])


def test_missing_metadata_is_all_zero():
    assert context_vector(0.01, 1.0, 1.0, (2.0, 1.0, 1.5), 0.003, valid=False) == [0.0] * 4
    assert context_vector(0.01, 1.0, 1.0, None, 0.003) == [0.0] * 4


def test_context_arrays_match_the_scalar_definition_and_drop_rows():
    arr: dict[str, np.ndarray] = {
        "exposure_s": np.array([1 / 500, 1 / 60], np.float32), "analog_gain": np.array([2.0, 4.0], np.float32),
        "digital_gain": np.array([1.5, 1.0], np.float32),
        "wb_gains": np.array([[2.0, 1.0, 1.6], [1.4, 1.0, 2.2]], np.float32), "label": np.zeros(2)}
    ctx = context_arrays(arr, 0.003)
    assert ctx.dtype == np.float32 and ctx.shape == (2, 4)
    for i in range(2):
        want = context_vector(float(arr["exposure_s"][i]), float(arr["analog_gain"][i]),
                              float(arr["digital_gain"][i]), tuple(arr["wb_gains"][i]), 0.003)
        np.testing.assert_allclose(ctx[i], want, rtol=1e-5, atol=1e-6)
    dropped = context_arrays(arr, 0.003, np.array([True, False]))
    np.testing.assert_array_equal(dropped[1], 0.0)
    np.testing.assert_array_equal(dropped[0], ctx[0])
    assert reference_exposure(arr) == pytest.approx(np.median([0.006, 4 / 60]), rel=1e-3)
    assert not context_arrays({"label": np.zeros(3)}, 1.0).any()  # data without metadata (VAST)


def test_fixed_drop_mask_drops_a_fifth():
    m = fixed_drop_mask(100)
    assert m.sum() == 80 and not m[0] and m[1]


def test_logvar_offset_calibrates_two_sigma_coverage():
    rng = np.random.default_rng(0)
    true = rng.normal(0, 0.1, 5000)
    mean = np.zeros(5000)
    lv = np.full(5000, np.log(0.05**2))  # overconfident by 2x
    off = calibrate.logvar_offset(mean, lv, true)
    cov = np.mean(np.abs(true) <= 2 * np.exp(0.5 * (lv + off)))
    assert abs(cov - 0.95) < 0.005 and off == pytest.approx(np.log(4.0) - 2 * np.log(2 / 1.96), abs=0.1)


def test_novelty_score_is_calibrated_on_its_own_distribution_and_flags_outliers():
    rng = np.random.default_rng(1)
    base = np.linspace(0.1, 0.5, 61)
    val = base * np.exp(rng.normal(0, 0.2, (2000, 1))) + rng.normal(0, 0.01, (2000, 61))
    nov = calibrate.novelty_stats(val)
    assert np.asarray(nov["components"]).shape == (calibrate.NOVELTY_COMPONENTS, 61)
    assert np.all(np.diff(nov["quantiles"]["d"]) >= 0) and nov["quantiles"]["p"][-1] == 1.0
    fresh = base * np.exp(rng.normal(0, 0.2, (2000, 1))) + rng.normal(0, 0.01, (2000, 61))
    s = calibrate.novelty_score(fresh, nov)
    assert abs(np.mean(s > 0.9) - 0.1) < 0.03  # calibrated: 10 % of known ground above 0.9
    odd = np.linspace(0.6, 0.05, 61)[None] + rng.normal(0, 0.01, (50, 61))
    assert np.all(calibrate.novelty_score(odd, nov) == 1.0)
    assert calibrate.auroc(s, calibrate.novelty_score(odd, nov)) > 0.99


def test_residual_covariance_is_symmetric():
    rng = np.random.default_rng(2)
    c = calibrate.residual_covariance(rng.normal(size=(100, 5)), rng.normal(size=(100, 5)))
    assert c.shape == (5, 5) and np.allclose(c, c.T) and np.all(np.diag(c) > 0)


def test_import_onnx_reproduces_the_exported_model(tmp_path):
    torch.manual_seed(0)
    src = build_model("cell", 61, 8).eval()
    # Non-trivial BatchNorm statistics, so the folded conv + BN pairs matter.
    for mod in src.modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            assert mod.running_mean is not None and mod.running_var is not None
            mod.running_mean.uniform_(-0.2, 0.2)
            mod.running_var.uniform_(0.5, 2.0)
            mod.weight.data.uniform_(0.5, 1.5)
    path = tmp_path / "v1.onnx"
    path.write_bytes(to_onnx(src, "1").SerializeToString())
    rgb = np.random.default_rng(3).integers(0, 256, (16, 48, 48, 3), dtype=np.uint8)
    dst = build_model("cell", 61, 8)
    n, fresh = import_onnx(dst, path, rgb)
    assert n > 200 and "classifier_spec.0.weight" in fresh
    x = torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255.0
    with torch.no_grad():
        a, b = src(x, torch.zeros(16, 4)), dst.eval()(x, torch.zeros(16, 4))
    torch.testing.assert_close(a[0], b[0], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(a[1], b[1], atol=1e-4, rtol=1e-4)
