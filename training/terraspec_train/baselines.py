"""Baselines that `evaluate` reports beside the model, all fitted on the training split.

- nearest class by mean patch RGB, predicting that class's mean spectrum and friction;
- a quadratic regression from the patch's mean RGB to the spectrum (ridge least squares
  on 1, r, g, b, r^2, g^2, b^2, rg, rb, gb): what the pixels' average colour alone says;
- friction lookup tables: the mean training friction of (class, condition), looked up
  with the true class and condition, or with the predicted class and the true condition.
"""

from __future__ import annotations

import numpy as np

RIDGE = 1e-4  # relative ridge weight of the quadratic fit (keeps it stable, barely biased)


def mean_rgb(rgb: np.ndarray) -> np.ndarray:
    """Mean colour [N, 3] in [0, 1] of uint8 patches [N, H, W, 3]."""
    mean: np.ndarray = rgb.reshape(len(rgb), -1, 3).mean(axis=1) / 255.0
    return mean


class MeanRGBBaseline:
    """Nearest class by mean patch RGB; predicts that class's mean spectrum and friction."""

    def __init__(self, train: dict[str, np.ndarray], n_classes: int) -> None:
        rgb = self._mean_rgb(train["rgb"])
        lab = train["label"]
        self.rgb = np.stack([rgb[lab == c].mean(0) for c in range(n_classes)])
        self.spec = np.stack([train["spectrum"][lab == c].mean(0) for c in range(n_classes)])
        fr = train["friction"]
        self.fric = np.stack([[np.nanmean(fr[lab == c]), np.log(max(1e-6, float(np.nanvar(fr[lab == c]))))]
                              if np.isfinite(fr[lab == c]).any() else [np.nan, 0.0] for c in range(n_classes)])

    @staticmethod
    def _mean_rgb(rgb: np.ndarray) -> np.ndarray:
        mean: np.ndarray = rgb.reshape(len(rgb), -1, 3).mean(axis=1)
        return mean

    def __call__(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(spectrum, class, friction) for uint8 patches."""
        d = ((self._mean_rgb(rgb)[:, None, :] - self.rgb[None]) ** 2).sum(-1)
        cls = d.argmin(1)
        return self.spec[cls], cls, self.fric[cls]


def quadratic_features(rgb01: np.ndarray) -> np.ndarray:
    """[N, 10] quadratic features of mean colours [N, 3]."""
    r, g, b = rgb01.T
    return np.stack([np.ones_like(r), r, g, b, r * r, g * g, b * b, r * g, r * b, g * b], 1)


class QuadraticRGBRegression:
    """Spectrum from the patch's mean RGB by a quadratic ridge regression."""

    def __init__(self, train: dict[str, np.ndarray]) -> None:
        x = quadratic_features(mean_rgb(train["rgb"]))
        lam = RIDGE * np.trace(x.T @ x) / x.shape[1]
        self.w = np.linalg.solve(x.T @ x + lam * np.eye(x.shape[1]), x.T @ train["spectrum"])

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """Predicted spectra [N, B], clipped to [0, 1]."""
        spec: np.ndarray = np.clip(quadratic_features(mean_rgb(rgb)) @ self.w, 0.0, 1.0)
        return spec


class FrictionLookup:
    """Mean training friction per (class, condition)."""

    def __init__(self, train: dict[str, np.ndarray], n_classes: int, n_conditions: int) -> None:
        t = np.full((n_classes, n_conditions), np.nan)
        for c in range(n_classes):
            for k in range(n_conditions):
                v = train["friction"][(train["label"] == c) & (train["condition"] == k)]
                if np.isfinite(v).any():
                    t[c, k] = np.nanmean(v)
        self.table = t

    def __call__(self, cls: np.ndarray, condition: np.ndarray) -> np.ndarray:
        """Friction for each (class, condition) pair."""
        friction: np.ndarray = self.table[cls.astype(int), condition.astype(int)]
        return friction
