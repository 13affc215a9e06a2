"""`evaluate`: the model and a nearest-class-by-mean-RGB baseline on test and unseen splits.

Writes metrics.json, report.md and PNGs; prints the headline table (the model card copies
it verbatim). An ONNX model's `terraspec.dataset` metadata lets evaluate regenerate the
exact dataset from its seed when the data directory is absent (the hash is checked).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from terraspec_train import metrics, plots
from terraspec_train.data.generate import DEFAULT_SIZES, load_split, make_dataset
from terraspec_train.data.manifest import MANIFEST_NAME, read_manifest
from terraspec_train.predict import Predictor, load_predictor, predict_all

PAPER = {"spectral_mse": 0.0015, "macro_f1": 0.79}
TARGETS = {"spectral_mse": "<= 0.0015", "macro_f1": ">= 0.90", "friction_mae": "<= 0.05",
           "friction_coverage_2sigma": "0.90-0.98"}
HEADLINE = ("spectral_mse", "spectral_angle_deg", "accuracy", "macro_f1", "friction_mae",
            "friction_coverage_2sigma", "unseen_spectral_mse")


def ensure_data(root: Path, pred: Predictor) -> dict:
    """The dataset manifest; regenerates from the model's dataset metadata if absent."""
    if not (root / MANIFEST_NAME).exists():
        ds = pred.dataset or {"seed": 0, "sizes": DEFAULT_SIZES}
        print(f"evaluate: {root} has no dataset; regenerating from seed {ds['seed']}")
        make_dataset(root, int(ds["seed"]), dict(ds["sizes"]) or DEFAULT_SIZES)
    man = read_manifest(root)
    want = pred.dataset.get("hash")
    if want and want != man["hash"]:
        raise RuntimeError(f"dataset hash {man['hash'][:12]} differs from the model's {want[:12]}")
    return man


class MeanRGBBaseline:
    """Nearest class by mean patch RGB; predicts that class's mean spectrum and friction."""

    def __init__(self, train: dict[str, np.ndarray], n_classes: int) -> None:
        rgb = self._mean_rgb(train["rgb"])
        lab = train["label"]
        self.rgb = np.stack([rgb[lab == c].mean(0) for c in range(n_classes)])
        self.spec = np.stack([train["spectrum"][lab == c].mean(0) for c in range(n_classes)])
        fr = train["friction"]
        self.fric = np.stack([[fr[lab == c].mean(), np.log(fr[lab == c].var())] for c in range(n_classes)])

    @staticmethod
    def _mean_rgb(rgb: np.ndarray) -> np.ndarray:
        return rgb.reshape(len(rgb), -1, 3).mean(axis=1)

    def __call__(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(spectrum, class, friction) for uint8 patches."""
        d = ((self._mean_rgb(rgb)[:, None, :] - self.rgb[None]) ** 2).sum(-1)
        cls = d.argmin(1)
        return self.spec[cls], cls, self.fric[cls]


def _report(spec: np.ndarray, cls: np.ndarray, fr: np.ndarray, data: dict[str, np.ndarray],
            classes: list[str]) -> dict:
    return {**metrics.spectral_report(spec, data["spectrum"]),
            **metrics.class_report(data["label"].astype(int), cls, classes),
            **metrics.friction_report(fr, data["friction"])}


def unseen_report(spec: np.ndarray, cls: np.ndarray, data: dict[str, np.ndarray],
                  unseen: list[str], classes: list[str], prototypes: np.ndarray) -> dict:
    """Per unseen class: MSE, the known class it is mostly taken for, nearest prototype."""
    out = {}
    for u, name in enumerate(unseen):
        m = data["label"] == u
        counts = np.bincount(cls[m], minlength=len(classes))
        mean_pred = spec[m].mean(0, keepdims=True)
        ang = metrics.spectral_angle_deg(np.repeat(mean_pred, len(classes), 0), prototypes)
        out[name] = {"n": int(m.sum()), "spectral_mse": metrics.spectral_mse(spec[m], data["spectrum"][m]),
                     "predicted_as": {classes[i]: round(float(counts[i] / m.sum()), 3)
                                      for i in np.argsort(-counts)[:3] if counts[i]},
                     "nearest_prototype": classes[int(ang.argmin())],
                     "nearest_prototype_angle_deg": float(ang.min())}
    return out


def _novelty(spec: np.ndarray, prototypes: np.ndarray) -> float:
    """Mean angle (deg) from each predicted spectrum to its nearest class prototype."""
    angs = np.stack([metrics.spectral_angle_deg(spec, np.repeat(p[None], len(spec), 0)) for p in prototypes], 1)
    return float(angs.min(1).mean())


def headline(rep: dict) -> dict:
    """The figures that go into the model card and `terraspec.metrics`."""
    return {k: round(float(rep[k]), 5) for k in HEADLINE if k in rep}


def table(model: dict, base: dict) -> str:
    """Markdown table of headline figures: model, baseline, paper, target."""
    rows = ["| metric | RS-Net | baseline (nearest class by mean RGB) | paper (VAST) | target |",
            "| --- | --- | --- | --- | --- |"]
    for k in HEADLINE:
        rows.append(f"| {k} | {model[k]:.5f} | {base[k]:.5f} | {PAPER.get(k, '-')} | {TARGETS.get(k, '-')} |")
    return "\n".join(rows)


def evaluate(model_path: Path, data_root: Path, out: Path, threads: int = 2) -> dict:
    """Evaluate a model and the baseline; writes out/metrics.json, report.md, PNGs."""
    pred = load_predictor(model_path, threads)
    man = ensure_data(data_root, pred)
    classes, unseen = man["classes"], man["unseen_classes"]
    protos = np.asarray(man["class_prototypes"])
    train, test, uns = (load_split(data_root, s) for s in ("train", "test", "unseen"))
    spec, logits, fr = predict_all(pred, test["rgb"], desc="test")
    u_spec, u_logits, u_fr = predict_all(pred, uns["rgb"], desc="unseen")
    base = MeanRGBBaseline(train, len(classes))
    b_spec, b_cls, b_fr = base(test["rgb"])
    bu_spec, bu_cls, _ = base(uns["rgb"])
    rep = _report(spec, logits.argmax(1), fr, test, classes)
    brep = _report(b_spec, b_cls, b_fr, test, classes)
    rep["unseen_spectral_mse"] = metrics.spectral_mse(u_spec, uns["spectrum"])
    brep["unseen_spectral_mse"] = metrics.spectral_mse(bu_spec, uns["spectrum"])
    rep["unseen"] = unseen_report(u_spec, u_logits.argmax(1), uns, unseen, classes, protos)
    brep["unseen"] = unseen_report(bu_spec, bu_cls, uns, unseen, classes, protos)
    rep["novelty_angle_deg"] = {"test": _novelty(spec, protos), "unseen": _novelty(u_spec, protos)}
    result = {"model": str(model_path), "kind": pred.kind, "dataset_hash": man["hash"],
              "n_test": len(test["label"]), "n_unseen": len(uns["label"]),
              "headline": headline(rep), "baseline_headline": headline(brep),
              "model_report": rep, "baseline_report": brep}
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(result, indent=1) + "\n")
    plots.write_all(out, man, test, uns, (spec, logits.argmax(1)), (u_spec, u_logits.argmax(1)), rep, brep)
    tab = table(result["headline"], result["baseline_headline"])
    (out / "report.md").write_text(plots.markdown(result, tab, classes))
    print(f"evaluate: {model_path} ({pred.kind}) on test ({len(test['label'])} patches) "
          f"and unseen ({len(uns['label'])} patches), dataset {man['hash'][:12]}")
    print(tab)
    print(f"evaluate: spectral MSE {rep['spectral_mse']:.5f}, macro F1 {rep['macro_f1']:.4f}, "
          f"friction MAE {rep['friction_mae']:.4f}, 2-sigma coverage {rep['friction_coverage_2sigma']:.3f} -> {out}")
    return result
