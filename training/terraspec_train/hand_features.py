"""The baselines every evaluation reports beside the model (model v3 issue):

- hand features + gradient boosting: 113 colour and texture statistics per patch
  (`patch_features`) and scikit-learn's histogram gradient boosting, one classifier for
  the material class and one for the surface condition;
- the true-spectrum oracle: logistic regression on the patch's *true* spectrum, what a
  perfect spectral head would hand a linear classifier (an upper reference, not a method).

Both are fitted on the same training patches as the model and scored on the same test
patches, so every figure says how far the model is from what the data allow.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage
from skimage.color import rgb2hsv, rgb2lab
from skimage.feature import graycomatrix, graycoprops, local_binary_pattern
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.linear_model import LogisticRegression
from sklearn.preprocessing import StandardScaler

from terraspec_train import metrics
from terraspec_train.aliases import Json

#: Percentiles of each channel (linear RGB, HSV, Lab).
PERCENTILES = (10, 50, 90)
#: Histogram bins per sRGB channel.
HIST_BINS = 8
#: Radial FFT bands (fractions of the Nyquist radius) whose energy shares are features.
FFT_BANDS = (0.0, 0.1, 0.2, 0.35, 0.55, 1.0)
#: GLCM offsets (px) and angles (rad).
GLCM_DISTANCES = (1, 2, 4)
GLCM_ANGLES = (0.0, np.pi / 2)
GLCM_PROPS = ("contrast", "homogeneity", "energy", "correlation")
#: Boosting: iterations, learning rate, leaves per tree (scikit-learn's early stopping on a
#: 10 % validation share of the training patches, from EARLY_STOPPING_MIN patches on).
EARLY_STOPPING_MIN = 2000
BOOST_ITERATIONS = 300
BOOST_LEARNING_RATE = 0.08
BOOST_LEAVES = 31


def _linear(srgb: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    return out


def _channel_stats(img: np.ndarray) -> list[float]:
    flat = img.reshape(-1, img.shape[-1])
    pct = np.percentile(flat, PERCENTILES, axis=0)
    return [*flat.mean(0), *flat.std(0), *pct.ravel()]


def _fft_bands(grey: np.ndarray) -> list[float]:
    power = np.abs(np.fft.fftshift(np.fft.fft2(grey - grey.mean()))) ** 2
    h, w = grey.shape
    yy, xx = np.mgrid[:h, :w]
    r = np.hypot((yy - h // 2) / (h / 2), (xx - w // 2) / (w / 2))
    total = power.sum() + 1e-12
    return [float(power[(r >= lo) & (r < hi)].sum() / total) for lo, hi in zip(FFT_BANDS[:-1], FFT_BANDS[1:],
                                                                               strict=True)]


def patch_features(rgb: np.ndarray) -> np.ndarray:
    """The hand features [F] of one uint8 patch [H, W, 3]: mean, std and percentiles per
    channel in linear RGB, HSV and Lab; sRGB histograms; gradient-magnitude statistics;
    a uniform LBP histogram; GLCM statistics; FFT band energy shares."""
    srgb = rgb.astype(np.float64) / 255.0
    grey8 = (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]).astype(np.uint8)
    grey = grey8.astype(np.float64) / 255.0
    feats = [*_channel_stats(_linear(srgb)), *_channel_stats(rgb2hsv(srgb)), *_channel_stats(rgb2lab(srgb) / 100.0)]
    for c in range(3):
        feats.extend(np.histogram(srgb[..., c], bins=HIST_BINS, range=(0.0, 1.0))[0] / srgb[..., c].size)
    grad = np.hypot(ndimage.sobel(grey, 0), ndimage.sobel(grey, 1))
    feats.extend([grad.mean(), grad.std(), *np.percentile(grad, PERCENTILES)])
    lbp = local_binary_pattern(grey8, 8, 1, method="uniform")
    feats.extend(np.histogram(lbp, bins=10, range=(0, 10))[0] / lbp.size)
    glcm = graycomatrix(grey8 // 8, GLCM_DISTANCES, GLCM_ANGLES, levels=32, symmetric=True, normed=True)
    for prop in GLCM_PROPS:
        feats.extend(np.nan_to_num(graycoprops(glcm, prop)).ravel())
    feats.extend(_fft_bands(grey))
    return np.asarray(feats, np.float32)


def features(rgb: np.ndarray) -> np.ndarray:
    """patch_features of every patch of uint8 [N, H, W, 3] -> [N, F]."""
    return np.stack([patch_features(p) for p in rgb])


def split_features(root: Path, split: str, rgb: np.ndarray) -> np.ndarray:
    """`features` of a whole split's patches, cached in the dataset directory (keyed by
    the split's patch count and a checksum of its pixels, so a regenerated split is
    never served stale features)."""
    key = f"{len(rgb)}-{zlib.crc32(np.ascontiguousarray(rgb).data):08x}"
    path = root / f"hand-features-{split}-{key}.npy"
    if path.exists():
        cached: np.ndarray = np.load(path)
        return cached
    x = features(rgb)
    np.save(path, x)
    return x


@dataclass
class Classifiers:
    """A class and a condition classifier with scikit-learn's predict_proba."""

    material: HistGradientBoostingClassifier | LogisticRegression
    condition: HistGradientBoostingClassifier | LogisticRegression
    scaler: StandardScaler | None = None

    def probabilities(self, x: np.ndarray, n_classes: int, n_conditions: int) -> tuple[np.ndarray, np.ndarray]:
        """(class [N, C], condition [N, M]) probabilities of inputs `x`, columns for every
        class even where the training patches lacked one."""
        if self.scaler is not None:
            x = self.scaler.transform(x)
        return _full(self.material, x, n_classes), _full(self.condition, x, n_conditions)


def _full(clf: HistGradientBoostingClassifier | LogisticRegression, x: np.ndarray, k: int) -> np.ndarray:
    p = np.zeros((len(x), k))
    p[:, np.asarray(clf.classes_, int)] = clf.predict_proba(x)
    return p


def fit_boosting(x: np.ndarray, label: np.ndarray, condition: np.ndarray, seed: int = 0) -> Classifiers:
    """Gradient boosting on hand features `x` [N, F]: one classifier per target."""
    def one(y: np.ndarray) -> HistGradientBoostingClassifier:
        return HistGradientBoostingClassifier(max_iter=BOOST_ITERATIONS, learning_rate=BOOST_LEARNING_RATE,
                                              max_leaf_nodes=BOOST_LEAVES,
                                              early_stopping=len(x) >= EARLY_STOPPING_MIN,
                                              random_state=seed).fit(x, y)

    return Classifiers(one(label), one(condition))


def fit_oracle(spectra: np.ndarray, label: np.ndarray, condition: np.ndarray) -> Classifiers:
    """Multinomial logistic regression on standardised true spectra [N, B], per target."""
    scaler = StandardScaler().fit(spectra)
    z = scaler.transform(spectra)

    def one(y: np.ndarray) -> LogisticRegression:
        return LogisticRegression(max_iter=2000, C=1.0).fit(z, y)

    return Classifiers(one(label), one(condition), scaler)


def report(class_p: np.ndarray, cond_p: np.ndarray, data: dict[str, np.ndarray], classes: list[str]) -> Json:
    """Macro F1, accuracy, condition accuracy and both heads' ECE of a baseline's
    probabilities on `data`."""
    lab, cond = data["label"].astype(int), data["condition"].astype(int)
    r = metrics.class_report(lab, class_p.argmax(1), classes)
    return {"n": len(lab), "macro_f1": r["macro_f1"], "accuracy": r["accuracy"],
            "condition_accuracy": float(np.mean(cond_p.argmax(1) == cond)),
            "class_ece": metrics.expected_calibration_error(class_p, lab),
            "condition_ece": metrics.expected_calibration_error(cond_p, cond)}


@dataclass
class Baselines:
    """Both baselines fitted on one training set."""

    boosting: Classifiers
    oracle: Classifiers

    @staticmethod
    def fit(train: dict[str, np.ndarray], train_features: np.ndarray) -> Baselines:
        """Fit on training arrays and their hand features (rows aligned)."""
        lab, cond = train["label"].astype(int), train["condition"].astype(int)
        return Baselines(fit_boosting(train_features, lab, cond), fit_oracle(train["spectrum"], lab, cond))

    def score(self, data: dict[str, np.ndarray], data_features: np.ndarray, classes: list[str],
              conditions: list[str]) -> Json:
        """{"hand_features_boosting", "oracle_true_spectrum"} reports on `data`."""
        c, m = len(classes), len(conditions)
        return {"hand_features_boosting": report(*self.boosting.probabilities(data_features, c, m), data, classes),
                "oracle_true_spectrum": report(*self.oracle.probabilities(data["spectrum"], c, m), data, classes)}
