"""Figures and the Markdown report of `evaluate` (small PNGs, matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from terraspec_train.aliases import Arrays, Json  # noqa: E402

DPI = 72  # keeps every PNG well under 100 kB


def _confusion_png(path: Path, cm: list[list[int]], classes: list[str], title: str) -> None:
    m = np.asarray(cm, dtype=float)
    m = m / np.maximum(1, m.sum(1, keepdims=True))
    fig, ax = plt.subplots(figsize=(5.2, 4.6))
    ax.imshow(m, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(classes)):
        for j in range(len(classes)):
            ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=7,
                    color="white" if m[i, j] > 0.5 else "black")
    ax.set_xticks(range(len(classes)), classes, rotation=45, ha="right")
    ax.set_yticks(range(len(classes)), classes)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _spectra_png(path: Path, wl: np.ndarray, names: list[str], true: np.ndarray, pred: np.ndarray,
                 label: np.ndarray, title: str) -> None:
    cols = 4
    rows = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3 * cols, 2.3 * rows), sharex=True, squeeze=False)
    for c, name in enumerate(names):
        ax = axes[c // cols][c % cols]
        idx = np.flatnonzero(label == c)[:3]
        for k, i in enumerate(idx):
            ax.plot(wl, true[i], color=f"C{k}", lw=1.2, label="true" if k == 0 else None)
            ax.plot(wl, pred[i], color=f"C{k}", lw=1.2, ls="--", label="RS-Net" if k == 0 else None)
        ax.set_title(name, fontsize=9)
        ax.set_ylim(0, 1)
    for ax in axes.flat[len(names):]:
        ax.axis("off")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.supxlabel("wavelength (nm)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _rmse_png(path: Path, wl: np.ndarray, rep: Json, brep: Json) -> None:
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(wl, rep["per_band_rmse"], label="RS-Net")
    ax.plot(wl, brep["per_band_rmse"], label="baseline")
    ax.set_xlabel("wavelength (nm)")
    ax.set_ylabel("RMSE (reflectance)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _reliability_png(path: Path, rep: Json) -> None:
    """Reliability diagram: accuracy against mean confidence per confidence bin, for the
    class and the condition head (marker area by the bin's share of the patches)."""
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.8))
    for ax, head in zip(axes, ("class", "condition"), strict=True):
        bins = [b for b in rep.get(f"{head}_reliability", {}).get("bins", []) if b["n"]]
        total = max(1, sum(b["n"] for b in bins))
        ax.plot([0, 1], [0, 1], color="grey", lw=0.8, ls="--")
        ax.bar([0.5 * (b["lo"] + b["hi"]) for b in bins], [b["accuracy"] for b in bins], width=1 / 15,
               alpha=0.35, edgecolor="C0")
        ax.scatter([b["confidence"] for b in bins], [b["accuracy"] for b in bins],
                   s=[600 * b["n"] / total for b in bins], color="C0")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_xlabel("confidence (top label)")
        ax.set_ylabel("accuracy")
        ax.set_title(f"{head}: ECE {rep.get(f'{head}_ece', float('nan')):.3f}")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def write_all(out: Path, man: Json, test: Arrays, uns: Arrays, model_test: tuple[np.ndarray, np.ndarray],
              model_unseen: tuple[np.ndarray, np.ndarray], rep: Json, brep: Json) -> None:
    """confusion.png, confusion-baseline.png, spectra.png, unseen-spectra.png, band-rmse.png,
    reliability.png."""
    wl = np.asarray(man["wavelengths_nm"])
    classes = man["classes"]
    _confusion_png(out / "confusion.png", rep["confusion"], classes, "RS-Net (test)")
    _confusion_png(out / "confusion-baseline.png", brep["confusion"], classes, "mean-RGB baseline (test)")
    _spectra_png(out / "spectra.png", wl, classes, test["spectrum"], model_test[0], test["label"],
                 "test: true (solid) vs predicted (dashed)")
    _spectra_png(out / "unseen-spectra.png", wl, man["unseen_classes"], uns["spectrum"], model_unseen[0],
                 uns["label"], "unseen classes: true (solid) vs predicted (dashed)")
    _rmse_png(out / "band-rmse.png", wl, rep, brep)
    if "class_reliability" in rep:
        _reliability_png(out / "reliability.png", rep)
