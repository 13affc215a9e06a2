"""Metric functions on hand-checked inputs."""

from __future__ import annotations

import numpy as np
import pytest

from terraspec_train import metrics


def test_confusion_and_f1():
    true = np.array([0, 0, 1, 1, 2, 2])
    pred = np.array([0, 1, 1, 1, 2, 0])
    cm = metrics.confusion(true, pred, 3)
    assert cm.tolist() == [[1, 1, 0], [0, 2, 0], [1, 0, 1]]
    np.testing.assert_allclose(metrics.per_class_accuracy(cm), [0.5, 1.0, 0.5])
    # F1: class0 p=.5 r=.5 -> .5; class1 p=2/3 r=1 -> .8; class2 p=1 r=.5 -> 2/3
    assert abs(metrics.macro_f1(cm) - (0.5 + 0.8 + 2 / 3) / 3) < 1e-12


def test_spectral_measures():
    a = np.array([[0.1, 0.2, 0.3], [0.5, 0.5, 0.5]])
    assert metrics.spectral_mse(a, a) == 0
    np.testing.assert_allclose(metrics.spectral_angle_deg(a, 2 * a), 0, atol=1e-3)
    b = a + np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(metrics.per_band_rmse(b, a), [np.sqrt(0.005), 0, 0])


def test_friction_coverage():
    mean = np.zeros(4)
    true = np.array([0.05, 0.15, -0.19, 0.3])
    logvar = np.full(4, np.log(0.1**2))  # sigma 0.1 -> +-0.2
    assert metrics.coverage_2sigma(mean, logvar, true) == 0.75
    assert abs(metrics.friction_mae(mean, true) - 0.1725) < 1e-12


def test_ece_of_a_calibrated_and_an_overconfident_head():
    rng = np.random.default_rng(0)
    n = 20000
    # Labels drawn from the predicted distribution: calibrated by construction.
    logits = rng.normal(0.0, 1.5, (n, 5))
    p = metrics.softmax(logits)
    true = np.array([rng.choice(5, p=row) for row in p])
    assert metrics.expected_calibration_error(p, true) < 0.02
    # The same labels read through logits three times as sharp: confidently wrong.
    sharp = metrics.probability_report(3 * logits, true)
    assert sharp["ece"] > 0.15
    calm = metrics.probability_report(logits, true)
    assert calm["nll"] < sharp["nll"] and calm["brier"] < sharp["brier"] and calm["accuracy"] == sharp["accuracy"]
    bins = metrics.reliability(p, true)["bins"]
    assert len(bins) == metrics.ECE_BINS and sum(b["n"] for b in bins) == n


def test_temperature_scaling_recovers_the_sharpening_and_keeps_accuracy():
    """Overconfidence by heavy-tailed logit noise, not by the scaling the method assumes:
    the fitted temperature must still lower the NLL and the ECE and keep every argmax."""
    from terraspec_train.calibrate import fit_temperature

    rng = np.random.default_rng(1)
    n = 6000
    clean = rng.normal(0.0, 1.0, (n, 6))
    true = np.array([rng.choice(6, p=row) for row in metrics.softmax(clean)])
    noisy = 2.5 * clean + rng.standard_t(2, (n, 6))  # heavy tails on top of over-sharp logits
    t = fit_temperature(noisy, true)
    before, after = metrics.probability_report(noisy, true), metrics.probability_report(noisy / t, true)
    assert t > 1.5, t
    assert after["nll"] < before["nll"] and after["ece"] < 0.5 * before["ece"]
    assert after["accuracy"] == before["accuracy"]
    # Already calibrated logits keep a temperature near 1.
    assert abs(fit_temperature(clean, true) - 1.0) < 0.1


def test_transfer_factors_are_fitted_on_the_other_folds_and_keep_accuracy():
    """Folds over-sharp by different factors, with heavy-tailed logit noise: a fold's factor
    comes from the others' validation outputs only, and dividing by it keeps every argmax."""
    from terraspec_train import transfer

    rng = np.random.default_rng(4)

    def fold(sharpness: float, noise: float, n: int = 3000) -> transfer.FoldValidation:
        clean = rng.normal(0.0, 1.0, (n, 6))
        true = np.array([rng.choice(6, p=row) for row in metrics.softmax(clean)])
        cond = rng.normal(0.0, 1.0, (n, 3))
        cond_true = np.array([rng.choice(3, p=row) for row in metrics.softmax(cond)])
        logits = sharpness * clean + noise * rng.standard_t(3, (n, 6))
        return {"class": (logits, true), "condition": (cond, cond_true)}

    # Fold a calibrated, b and c over-sharp with heavy-tailed noise (a camera they never saw).
    folds = {"a": fold(1.0, 0.0), "b": fold(2.5, 1.0), "c": fold(2.5, 1.0)}
    without_a, without_b = transfer.factors(folds, leave_out="a"), transfer.factors(folds, leave_out="b")
    assert without_a["folds"] == ["b", "c"] and without_b["folds"] == ["a", "c"]
    # Only over-sharp folds: a large factor; one calibrated-ish fold among them: a smaller one.
    assert without_a["class"] > 2.0 and without_a["class"] > without_b["class"] + 0.3, (without_a, without_b)
    assert abs(without_a["condition"] - 1.0) < 0.15, without_a
    logits = folds["a"]["class"][0]
    outputs = (np.zeros((len(logits), 2)), logits, np.zeros((len(logits), 2)), folds["a"]["condition"][0])
    _, class_logits, _, condition_logits = transfer.apply(outputs, without_a)
    assert np.allclose(class_logits * without_a["class"], logits)
    assert (class_logits.argmax(1) == logits.argmax(1)).all()
    assert np.allclose(condition_logits * without_a["condition"], folds["a"]["condition"][0])
    with pytest.raises(ValueError, match="no fold"):
        transfer.factors({"a": folds["a"]}, leave_out="a")


def test_a_head_keeps_its_transfer_factor_only_where_nll_and_brier_both_fall():
    from terraspec_train import transfer

    def report(nll: float, brier: float) -> dict[str, float]:
        return {"nll": nll, "brier": brier}

    before = {"a": {"class": report(1.5, 0.70), "condition": report(0.50, 0.33)},
              "b": {"class": report(1.8, 0.80), "condition": report(1.00, 0.50)}}
    # class: both fall on average (one fold a little worse); condition: the NLL rises.
    after = {"a": {"class": report(1.51, 0.69), "condition": report(0.49, 0.32)},
             "b": {"class": report(1.70, 0.78), "condition": report(1.03, 0.49)}}
    decision = transfer.decide(before, after)
    assert decision["class"]["kept"] and not decision["condition"]["kept"], decision
    assert abs(decision["class"]["nll_change"] - (-0.045)) < 1e-12
    assert abs(decision["condition"]["brier_change"] - (-0.01)) < 1e-12
    found = transfer.restrict({"folds": ["a", "b"], "class": 1.3, "condition": 1.4}, decision)
    assert found == {"folds": ["a", "b"], "class": 1.3, "condition": 1.0}
