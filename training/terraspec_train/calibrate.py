"""What export derives from the validation split: the friction variance calibration, the
class and condition temperatures (model contract v3), the covariance of spectral
residuals and the novelty statistics (model contract v2).

Novelty (`terraspec.novelty`, kind ``pca_mahalanobis``), computed from a predicted
spectrum s [B]:

    x = s - mean                                   (mean [B])
    z_j = sum_b components[j][b] * x[b]            (components [k][B], orthonormal rows)
    r = x - sum_j z_j * components[j]              (residual outside the k components)
    d = sqrt( sum_j z_j^2 / variances[j] + sum_b r[b]^2 / residual_variance )
    score = interpolate(d, quantiles.d, quantiles.p)   (piecewise linear; 0 below d[0],
                                                       1 above the last d)

so `score` is the share of in-distribution (validation) patches whose distance is smaller:
0.99 means only 1 % of known ground is as far from the training spectra.
"""

from __future__ import annotations

import numpy as np
import torch

from terraspec_train.aliases import Json

#: Coverage the ±2 sigma interval is calibrated to on the validation split.
TARGET_COVERAGE = 0.95
#: Principal components kept for the novelty distance.
NOVELTY_COMPONENTS = 8
#: Probabilities at which the validation distance distribution is stored.
NOVELTY_P = (*[round(i / 100, 2) for i in range(100)], 0.995, 0.999, 1.0)


def logvar_offset(mean: np.ndarray, logvar: np.ndarray, true: np.ndarray,
                  target: float = TARGET_COVERAGE) -> float:
    """Offset c added to the log-variance so that ±2 sigma covers `target` of `true`."""
    ok = np.isfinite(true)
    t = np.abs(true[ok] - mean[ok]) / (2.0 * np.exp(0.5 * logvar[ok]))
    return float(2.0 * np.log(max(1e-6, float(np.quantile(t, target)))))


def residual_covariance(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Covariance [B, B] of the spectral residuals pred - true (symmetric)."""
    c = np.cov((pred - true).astype(np.float64), rowvar=False)
    sym: np.ndarray = 0.5 * (c + c.T)
    return sym


def novelty_distance(spec: np.ndarray, nov: Json) -> np.ndarray:
    """Distance d per spectrum [N] (see the module docstring)."""
    x = np.asarray(spec, np.float64) - np.asarray(nov["mean"])
    comp = np.asarray(nov["components"])
    z = x @ comp.T
    r = x - z @ comp
    d2 = (z**2 / np.asarray(nov["variances"])).sum(1) + (r**2).sum(1) / float(nov["residual_variance"])
    d: np.ndarray = np.sqrt(d2)
    return d


def novelty_score(spec: np.ndarray, nov: Json) -> np.ndarray:
    """Calibrated novelty score in [0, 1] per spectrum [N]."""
    q = nov["quantiles"]
    p: np.ndarray = np.interp(novelty_distance(spec, nov), q["d"], q["p"], left=0.0, right=1.0)
    return p


def novelty_stats(val_spec: np.ndarray, k: int = NOVELTY_COMPONENTS) -> Json:
    """The `terraspec.novelty` object from predicted validation spectra [N, B]: the basis
    from the even-indexed patches, the distance quantiles from the odd-indexed ones (a
    basis scores its own patches too well, so in-sample quantiles would over-flag)."""
    allx = np.asarray(val_spec, np.float64)
    x, held = allx[0::2], allx[1::2]
    mean = x.mean(0)
    xc = x - mean
    _, sv, vt = np.linalg.svd(xc, full_matrices=False)
    comp = vt[:k]
    var = sv[:k] ** 2 / max(1, len(x) - 1)
    r = xc - (xc @ comp.T) @ comp
    res_var = float(max(1e-12, (r**2).sum(1).mean()))
    nov: Json = {"kind": "pca_mahalanobis", "input": "spectrum", "mean": mean.tolist(), "components": comp.tolist(),
           "variances": var.tolist(), "residual_variance": res_var}
    d = novelty_distance(held, nov)
    qd = np.quantile(d, NOVELTY_P)
    qd = np.maximum.accumulate(qd)  # non-decreasing for interpolation
    nov["quantiles"] = {"p": list(NOVELTY_P), "d": [float(v) for v in qd]}
    nov["n_basis"], nov["n_quantiles"] = len(x), len(held)
    return nov


def round_json(obj: object, nd: int = 7) -> object:
    """Floats rounded to `nd` significant digits, recursively (smaller metadata)."""
    if isinstance(obj, float):
        return float(f"{obj:.{nd}g}")
    if isinstance(obj, dict):
        return {k: round_json(v, nd) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [round_json(v, nd) for v in obj]
    return obj


def auroc(neg: np.ndarray, pos: np.ndarray) -> float:
    """Area under the ROC curve of scores `pos` (should be high) against `neg`."""
    s = np.concatenate([neg, pos])
    ranks = s.argsort().argsort() + 1.0
    # average ranks for ties
    order = np.argsort(s)
    sorted_s = s[order]
    i = 0
    while i < len(s):
        j = i
        while j + 1 < len(s) and sorted_s[j + 1] == sorted_s[i]:
            j += 1
        if j > i:
            ranks[order[i:j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    rp = ranks[len(neg):].sum()
    return float((rp - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


#: Search interval of the temperature (log scale) and the golden-section iterations.
TEMPERATURE_RANGE = (0.05, 20.0)
TEMPERATURE_STEPS = 60


def _nll(logits: np.ndarray, true: np.ndarray, t: float) -> float:
    z = np.asarray(logits, np.float64) / t
    z = z - z.max(axis=1, keepdims=True)
    log_p = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
    return float(-np.mean(log_p[np.arange(len(true)), true]))


def fit_temperature(logits: np.ndarray, true: np.ndarray) -> float:
    """Temperature scaling (Guo et al. 2017): the T > 0 minimising the negative
    log-likelihood of softmax(logits / T) on `true`, by golden-section search over log T
    (the NLL is convex in 1/T). Dividing by one T keeps every argmax, so accuracy cannot
    change; the returned T never raises the NLL above T = 1's."""
    lo, hi = np.log(TEMPERATURE_RANGE[0]), np.log(TEMPERATURE_RANGE[1])
    g = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = _nll(logits, true, float(np.exp(a))), _nll(logits, true, float(np.exp(b)))
    for _ in range(TEMPERATURE_STEPS):
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = _nll(logits, true, float(np.exp(a)))
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = _nll(logits, true, float(np.exp(b)))
    t = float(np.exp(0.5 * (lo + hi)))
    return t if _nll(logits, true, t) <= _nll(logits, true, 1.0) else 1.0


def calibrate_temperatures(model: torch.nn.Module, outputs: dict[str, np.ndarray], val: dict[str, np.ndarray]
                           ) -> Json:
    """Fit the class and condition temperatures of `model` (an RSNet) on its validation
    `outputs` (forward_all on `val`) and set them in place; returns {"class_temperature",
    "condition_temperature", "validation_before", "validation_after"} (the probability
    reports of both heads on `val` before and after)."""
    from terraspec_train.metrics import probability_report

    found: Json = {"validation_before": {}, "validation_after": {}}
    for head, logits_key, truth_key in (("class", "class_logits", "label"),
                                        ("condition", "condition_logits", "condition")):
        buffer = getattr(model, f"{head}_temperature")
        raw = outputs[logits_key] * float(buffer)  # the logits before the current temperature
        true = val[truth_key].astype(int)
        t = fit_temperature(raw, true)
        with torch.no_grad():
            buffer.fill_(t)
        found[f"{head}_temperature"] = t
        found["validation_before"][head] = probability_report(raw, true)
        found["validation_after"][head] = probability_report(raw / t, true)
    return found
