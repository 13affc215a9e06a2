"""Metric functions on hand-checked inputs."""

from __future__ import annotations

import numpy as np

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
