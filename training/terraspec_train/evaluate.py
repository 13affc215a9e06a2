"""`evaluate`: the model against baselines on its own test split, per render family, on the
demo family and, given a LOFO directory, leave-one-family-out.

Always reported: spectral MSE, class accuracy / macro F1, friction MAE, +-2 sigma
coverage and the interval's median width; per condition (dry / wet / icy) spectral MSE
and friction MAE; baselines: nearest class by mean RGB, quadratic mean-RGB regression of
the spectrum, and friction lookups (true class + true condition; predicted class + true
condition). Classes the split could not hold out (one surface) are excluded from the
headline and reported apart. Writes metrics.json, report.md and PNGs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from terraspec_train import lofo, metrics, plots, report
from terraspec_train.baselines import FrictionLookup, MeanRGBBaseline, QuadraticRGBRegression
from terraspec_train.data.generate import DEFAULT_SIZES, load_split, make_dataset, select
from terraspec_train.data.manifest import GENERATOR_VERSION, MANIFEST_NAME, read_manifest
from terraspec_train.predict import Outputs, Predictor, load_predictor, predict_all

__all__ = ["MeanRGBBaseline", "evaluate", "flat_metrics", "score"]

#: The flat `terraspec.metrics` figures (prefixed test_ and lofo_).
FLAT = ("spectral_mse", "macro_f1", "condition_accuracy", "friction_mae", "friction_coverage_2sigma",
        "friction_interval_width_median")


def ensure_data(root: Path, pred: Predictor) -> dict:
    """The dataset manifest; generates it if absent (from the model's seed and sizes when
    the model was trained on this generator version, else the default dataset)."""
    ds = pred.dataset or {}
    same = str(ds.get("generator_version", GENERATOR_VERSION)) == GENERATOR_VERSION
    if not (root / MANIFEST_NAME).exists():
        seed = int(ds.get("seed", 0)) if same else 0
        sizes = dict(ds.get("sizes") or DEFAULT_SIZES) if same else DEFAULT_SIZES
        print(f"evaluate: {root} has no dataset; generating generator v{GENERATOR_VERSION}, seed {seed}")
        make_dataset(root, seed, sizes)
    man = read_manifest(root)
    want = ds.get("hash")
    if same and want and want != man["hash"]:
        raise RuntimeError(f"dataset hash {man['hash'][:12]} differs from the model's {want[:12]}")
    if not same:
        print(f"evaluate: the model was trained on generator v{ds.get('generator_version')}; "
              f"every family of this v{GENERATOR_VERSION} dataset is new to it")
    return man


def _per_condition(spec: np.ndarray, fr: np.ndarray, data: dict, conditions: list[str]) -> dict:
    out = {}
    for k, name in enumerate(conditions):
        m = data["condition"] == k
        if m.any():
            out[name] = {"n": int(m.sum()), "spectral_mse": metrics.spectral_mse(spec[m], data["spectrum"][m]),
                         "friction_mae": metrics.finite_mae(fr[m, 0], data["friction"][m])}
    return out


def score(outputs: Outputs, data: dict[str, np.ndarray], classes: list[str], conditions: list[str]) -> dict:
    """A model's report on some patches: spectra, classes, friction, per condition."""
    spec, logits, fr = outputs
    return {"n": int(len(data["label"])), **metrics.spectral_report(spec, data["spectrum"]),
            **metrics.class_report(data["label"].astype(int), logits.argmax(1), classes),
            **metrics.friction_report(fr, data["friction"]),
            "condition_accuracy": None,  # the v1 contract has no condition output
            "per_condition": _per_condition(spec, fr, data, conditions)}


def _baselines(train: dict, test: dict, model_cls: np.ndarray, classes: list[str], conditions: list[str]) -> dict:
    near = MeanRGBBaseline(train, len(classes))
    b_spec, b_cls, b_fr = near(test["rgb"])
    quad = QuadraticRGBRegression(train)(test["rgb"])
    look = FrictionLookup(train, len(classes), len(conditions))
    return {"nearest_class": score((b_spec, np.eye(len(classes))[b_cls], b_fr), test, classes, conditions),
            "quadratic_rgb": {"spectral_mse": metrics.spectral_mse(quad, test["spectrum"]),
                              "per_condition": _per_condition(quad, np.zeros((len(quad), 2)) + np.nan, test,
                                                              conditions)},
            "lookup_true_class": {"friction_mae": metrics.finite_mae(look(test["label"], test["condition"]),
                                                                     test["friction"])},
            "lookup_predicted_class": {"friction_mae": metrics.finite_mae(look(model_cls, test["condition"]),
                                                                          test["friction"])}}


def held_mask(data: dict, man: dict) -> np.ndarray:
    """Patches of classes whose test surfaces are independent of the train ones."""
    held = [i for i, c in enumerate(man["classes"]) if man.get("held_out", {}).get(c, True)]
    return np.isin(data["label"], held)


def flat_metrics(own: dict, lofo_result: dict | None) -> dict:
    """The `terraspec.metrics` keys: test_* from the own split, lofo_* as fold means."""
    out = {f"test_{k}": (None if own.get(k) is None else round(float(own[k]), 5)) for k in FLAT}
    if lofo_result:
        for k in FLAT:
            v = lofo.fold_mean(lofo_result, k)
            out[f"lofo_{k}"] = None if np.isnan(v) else round(v, 5)
    return out


def _by_family(pred: Predictor, data: dict, man: dict, split: str) -> dict:
    out: dict = {}
    if "family" not in data:  # VAST has no render families
        return out
    for fi, name in enumerate(man["family_order"]):
        m = data["family"] == fi
        if m.any():
            d = select(data, m)
            out[name] = score(predict_all(pred, d["rgb"], desc=f"{split} {name}"), d, man["classes"],
                              man["conditions"])
    return out


def evaluate(model_path: Path, data_root: Path, out: Path, threads: int = 2, lofo_dir: Path | None = None,
             lofo_minutes: float = lofo.FOLD_MINUTES, lofo_epochs: int = lofo.FOLD_EPOCHS) -> dict:
    """Evaluate a model; writes out/metrics.json, report.md, PNGs; returns the result."""
    pred = load_predictor(model_path, threads)
    man = ensure_data(data_root, pred)
    classes, conds = man["classes"], man["conditions"]
    train, test_all, uns = (load_split(data_root, s) for s in ("train", "test", "unseen"))
    held = held_mask(test_all, man)
    test = select(test_all, held)
    outs = predict_all(pred, test["rgb"], desc="test")
    rep = score(outs, test, classes, conds)
    rep["baselines"] = _baselines(train, test, outs[1].argmax(1), classes, conds)
    not_held = select(test_all, ~held)
    rep["not_held_out"] = (score(predict_all(pred, not_held["rgb"], desc="not held out"), not_held, classes, conds)
                           if len(not_held["label"]) else None)
    rep["families"] = _by_family(pred, test, man, "test")
    if (data_root / "demo.npz").exists():
        demo = load_split(data_root, "demo")
        demo = select(demo, held_mask(demo, man))
        rep["demo"] = score(predict_all(pred, demo["rgb"], desc="demo"), demo, classes, conds)
    u_spec, u_logits, _ = predict_all(pred, uns["rgb"], desc="unseen")
    protos = np.asarray(man["class_prototypes"])
    rep["unseen_spectral_mse"] = metrics.spectral_mse(u_spec, uns["spectrum"])
    rep["unseen"] = report.unseen_report(u_spec, u_logits.argmax(1), uns, man["unseen_classes"], classes, protos)
    rep["novelty_angle_deg"] = {"test": report.novelty(outs[0], protos), "unseen": report.novelty(u_spec, protos)}
    lofo_result = None
    if lofo_dir is not None:
        lofo_result = lofo.run_lofo(data_root, test, lofo_dir, lambda o, d: score(o, d, classes, conds),
                                    lofo_minutes, lofo_epochs, threads)
    result = {"model": str(model_path), "kind": pred.kind, "dataset_hash": man["hash"],
              "model_dataset": pred.dataset, "n_test": int(len(test["label"])), "n_unseen": len(uns["label"]),
              "held_out": man.get("held_out", {}), "surfaces": man.get("surfaces", {}),
              "headline": flat_metrics(rep, lofo_result), "model_report": rep, "lofo": lofo_result}
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(result, indent=1) + "\n")
    base = rep["baselines"]["nearest_class"]
    plots.write_all(out, man, test, uns, (outs[0], outs[1].argmax(1)), (u_spec, u_logits.argmax(1)), rep, base)
    text = report.markdown(result, man)
    (out / "report.md").write_text(text)
    print(text)
    return result
