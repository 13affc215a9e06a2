"""Evaluation metrics (pure numpy) for spectra, classes and friction."""

from __future__ import annotations

import numpy as np

from terraspec_train.aliases import Json


def spectral_mse(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean squared error over all patches and bands (the paper's metric)."""
    return float(np.mean((pred - true) ** 2))


def per_band_rmse(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """RMSE per band, [B]."""
    rmse: np.ndarray = np.sqrt(np.mean((pred - true) ** 2, axis=0))
    return rmse


def spectral_angle_deg(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Spectral angle per patch in degrees, [N]."""
    num = np.sum(pred * true, axis=1)
    den = np.linalg.norm(pred, axis=1) * np.linalg.norm(true, axis=1) + 1e-12
    angle: np.ndarray = np.degrees(np.arccos(np.clip(num / den, -1.0, 1.0)))
    return angle


def confusion(true: np.ndarray, pred: np.ndarray, n: int) -> np.ndarray:
    """Confusion matrix [n, n], rows = true class, columns = predicted."""
    m = np.zeros((n, n), dtype=np.int64)
    np.add.at(m, (true, pred), 1)
    return m


def per_class_accuracy(cm: np.ndarray) -> np.ndarray:
    """Recall per class from a confusion matrix."""
    recall: np.ndarray = np.diag(cm) / np.maximum(1, cm.sum(axis=1))
    return recall


def macro_f1(cm: np.ndarray) -> float:
    """Unweighted mean of per-class F1 scores over the classes present in the truth
    (a class with no true patch has no F1; predictions into it still cost the true
    classes their recall)."""
    tp = np.diag(cm).astype(float)
    prec = tp / np.maximum(1, cm.sum(axis=0))
    rec = tp / np.maximum(1, cm.sum(axis=1))
    f1 = np.where(prec + rec > 0, 2 * prec * rec / np.maximum(1e-12, prec + rec), 0.0)
    present = cm.sum(axis=1) > 0
    return float(f1[present].mean()) if present.any() else 0.0


def friction_mae(mean: np.ndarray, true: np.ndarray) -> float:
    """Mean absolute error of the predicted friction mean."""
    return float(np.mean(np.abs(mean - true)))


def coverage_2sigma(mean: np.ndarray, logvar: np.ndarray, true: np.ndarray) -> float:
    """Share of true values inside mean +- 2 sigma (ideal Gaussian: 95.4 %)."""
    sigma = np.exp(0.5 * logvar)
    return float(np.mean(np.abs(true - mean) <= 2 * sigma))


def spectral_report(spec: np.ndarray, true_spec: np.ndarray) -> Json:
    """The spectrum part of a report."""
    return {"spectral_mse": spectral_mse(spec, true_spec),
            "spectral_angle_deg": float(spectral_angle_deg(spec, true_spec).mean()),
            "per_band_rmse": per_band_rmse(spec, true_spec).tolist()}


def class_report(true: np.ndarray, pred: np.ndarray, classes: list[str]) -> Json:
    """The classification part of a report."""
    cm = confusion(true, pred, len(classes))
    return {"accuracy": float(np.mean(true == pred)), "macro_f1": macro_f1(cm),
            "per_class_accuracy": dict(zip(classes, per_class_accuracy(cm).tolist(), strict=True)),
            "confusion": cm.tolist()}


def friction_report(fr: np.ndarray, true: np.ndarray) -> Json:
    """The friction part of a report; `fr` is [N, 2] = (mean, log-variance)."""
    ok = np.isfinite(true)
    return {"friction_mae": friction_mae(fr[ok, 0], true[ok]),
            "friction_coverage_2sigma": coverage_2sigma(fr[ok, 0], fr[ok, 1], true[ok]),
            "friction_interval_width_median": interval_width_median(fr[ok, 1])}


def interval_width_median(logvar: np.ndarray) -> float:
    """Median width of the +-2 sigma interval (4 sigma), in friction units."""
    return float(np.median(4.0 * np.exp(0.5 * logvar)))


def finite_mae(pred: np.ndarray, true: np.ndarray) -> float:
    """MAE over the patches whose true value is finite (no-go classes carry NaN)."""
    ok = np.isfinite(true) & np.isfinite(pred)
    return float(np.mean(np.abs(pred[ok] - true[ok]))) if ok.any() else float("nan")


#: Equal-width confidence bins of the expected calibration error.
ECE_BINS = 15


def softmax(logits: np.ndarray) -> np.ndarray:
    """Row-wise softmax [N, K] of logits [N, K] (float64)."""
    z = np.asarray(logits, np.float64)
    z = np.exp(z - z.max(axis=1, keepdims=True))
    p: np.ndarray = z / z.sum(axis=1, keepdims=True)
    return p


def expected_calibration_error(prob: np.ndarray, true: np.ndarray, bins: int = ECE_BINS) -> float:
    """Top-label ECE: sum over equal-width confidence bins of |accuracy - confidence|,
    weighted by the bin's share of the patches (a confidence of exactly 1 is in the top bin)."""
    conf = prob.max(axis=1)
    hit = (prob.argmax(axis=1) == true).astype(np.float64)
    idx = np.minimum((conf * bins).astype(int), bins - 1)
    total = 0.0
    for b in range(bins):
        m = idx == b
        if m.any():
            total += m.mean() * abs(hit[m].mean() - conf[m].mean())
    return float(total)


def reliability(prob: np.ndarray, true: np.ndarray, bins: int = ECE_BINS) -> Json:
    """Per confidence bin: its patch count, mean confidence and accuracy (null where empty)."""
    conf = prob.max(axis=1)
    hit = prob.argmax(axis=1) == true
    idx = np.minimum((conf * bins).astype(int), bins - 1)
    rows = []
    for b in range(bins):
        m = idx == b
        rows.append({"lo": b / bins, "hi": (b + 1) / bins, "n": int(m.sum()),
                     "confidence": float(conf[m].mean()) if m.any() else None,
                     "accuracy": float(hit[m].mean()) if m.any() else None})
    return {"bins": rows}


def probability_report(logits: np.ndarray, true: np.ndarray) -> Json:
    """ECE (15 bins, top label), negative log-likelihood, Brier score (summed over classes,
    mean over patches) and accuracy of softmax(logits) against integer labels `true`."""
    p = softmax(logits)
    n = len(true)
    onehot = np.zeros_like(p)
    onehot[np.arange(n), true] = 1.0
    nll = float(-np.mean(np.log(np.clip(p[np.arange(n), true], 1e-12, None))))
    return {"ece": expected_calibration_error(p, true), "nll": nll,
            "brier": float(np.mean(((p - onehot) ** 2).sum(axis=1))),
            "accuracy": float(np.mean(p.argmax(axis=1) == true)), "n": n}
