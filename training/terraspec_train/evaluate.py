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

from terraspec_train import contract, lofo, metrics, plots, report
from terraspec_train.aliases import Arrays, Json
from terraspec_train.baselines import FrictionLookup, MeanRGBBaseline, QuadraticRGBRegression
from terraspec_train.data.families import family_index
from terraspec_train.data.generate import DEFAULT_SIZES, load_split, make_dataset, outside_families, select
from terraspec_train.data.manifest import GENERATOR_VERSION, MANIFEST_NAME, read_manifest
from terraspec_train.hand_features import Baselines, split_features
from terraspec_train.predict import Outputs, Predictor, load_predictor, predict_all

__all__ = ["MeanRGBBaseline", "evaluate", "flat_metrics", "score"]

#: The flat `terraspec.metrics` figures (prefixed test_ and lofo_).
FLAT = ("spectral_mse", "spectral_mse_best_gain", "macro_f1", "condition_accuracy", "friction_mae",
        "friction_coverage_2sigma", "friction_interval_width_median", "class_ece", "class_nll", "class_brier",
        "condition_ece", "condition_nll", "condition_brier")


def ensure_data(root: Path, pred: Predictor) -> Json:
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


def best_gain_mse(pred: np.ndarray, true: np.ndarray) -> float:
    """Spectral MSE after the best single gain per patch (the brightness oracle)."""
    g = (pred * true).sum(1) / np.maximum(1e-12, (pred * pred).sum(1))
    return metrics.spectral_mse(pred * g[:, None], true)


def _per_condition(spec: np.ndarray, fr: np.ndarray, data: Arrays, conditions: list[str],
                   cond_logits: np.ndarray | None = None, logits: np.ndarray | None = None) -> Json:
    out = {}
    for k, name in enumerate(conditions):
        m = data["condition"] == k
        if m.any():
            r = {"n": int(m.sum()), "spectral_mse": metrics.spectral_mse(spec[m], data["spectrum"][m]),
                 "friction_mae": metrics.finite_mae(fr[m, 0], data["friction"][m])}
            if cond_logits is not None and cond_logits.shape[1]:
                r["condition_accuracy"] = float(np.mean(cond_logits[m].argmax(1) == k))
            if logits is not None:
                r["accuracy"] = float(np.mean(logits[m].argmax(1) == data["label"][m]))
                fm = np.isfinite(data["friction"][m])
                if fm.any():
                    r["friction_coverage_2sigma"] = metrics.coverage_2sigma(
                        fr[m][fm, 0], fr[m][fm, 1], data["friction"][m][fm])
            out[name] = r
    return out


def condition_report(cond_logits: np.ndarray, data: Arrays, classes: list[str], conditions: list[str]) -> Json:
    """Condition accuracy overall, per material class and per condition, and the confusion."""
    if cond_logits.shape[1] == 0:
        return {"condition_accuracy": None}
    pred, true = cond_logits.argmax(1), data["condition"].astype(int)
    per_class = {c: float(np.mean(pred[data["label"] == i] == true[data["label"] == i]))
                 for i, c in enumerate(classes) if (data["label"] == i).any()}
    return {"condition_accuracy": float(np.mean(pred == true)), "condition_accuracy_per_class": per_class,
            "condition_confusion": metrics.confusion(true, pred, len(conditions)).tolist(),
            **_probabilities("condition", cond_logits, true)}


def _probabilities(head: str, logits: np.ndarray, true: np.ndarray) -> Json:
    """`<head>_ece`, `_nll`, `_brier` of softmax(logits) and its reliability bins."""
    r = metrics.probability_report(logits, true)
    return {f"{head}_ece": r["ece"], f"{head}_nll": r["nll"], f"{head}_brier": r["brier"],
            f"{head}_reliability": metrics.reliability(metrics.softmax(logits), true)}


def score(outputs: Outputs | tuple[np.ndarray, np.ndarray, np.ndarray], data: dict[str, np.ndarray],
          classes: list[str], conditions: list[str]) -> Json:
    """A model's report on some patches: spectra, classes, conditions, friction, per condition
    (`outputs` without condition logits: a baseline's, whose class scores are no
    probabilities either)."""
    spec, logits, fr = outputs[:3]
    cond = outputs[3] if len(outputs) > 3 else np.zeros((len(spec), 0), np.float32)
    probs = _probabilities("class", logits, data["label"].astype(int)) if len(outputs) > 3 else {}
    return {"n": len(data["label"]), **metrics.spectral_report(spec, data["spectrum"]), **probs,
            "spectral_mse_best_gain": best_gain_mse(spec, data["spectrum"]),
            **metrics.class_report(data["label"].astype(int), logits.argmax(1), classes),
            **metrics.friction_report(fr, data["friction"]),
            **condition_report(cond, data, classes, conditions),
            "per_condition": _per_condition(spec, fr, data, conditions, cond, logits)}


def _prior_lookup(prior: np.ndarray, cls: np.ndarray, cond: np.ndarray) -> np.ndarray:
    looked_up: np.ndarray = prior[cls.astype(int), cond.astype(int)]
    return looked_up


def _baselines(train: Arrays, test: Arrays, outs: Outputs, classes: list[str], conditions: list[str],
               prior: np.ndarray | None) -> Json:
    model_cls = outs[1].argmax(1)
    near = MeanRGBBaseline(train, len(classes))
    b_spec, b_cls, b_fr = near(test["rgb"])
    quad = QuadraticRGBRegression(train)(test["rgb"])
    look = FrictionLookup(train, len(classes), len(conditions))
    out = {"nearest_class": score((b_spec, np.eye(len(classes))[b_cls], b_fr), test, classes, conditions),
           "quadratic_rgb": {"spectral_mse": metrics.spectral_mse(quad, test["spectrum"]),
                             "per_condition": _per_condition(quad, np.zeros((len(quad), 2)) + np.nan, test,
                                                             conditions)},
           "lookup_true_class": {"friction_mae": metrics.finite_mae(look(test["label"], test["condition"]),
                                                                    test["friction"])},
           "lookup_predicted_class": {"friction_mae": metrics.finite_mae(look(model_cls, test["condition"]),
                                                                         test["friction"])}}
    if outs[3].shape[1]:
        mc = outs[3].argmax(1)
        out["lookup_predicted_class_condition"] = {
            "friction_mae": metrics.finite_mae(look(model_cls, mc), test["friction"])}
    if prior is not None:
        out["prior_true_class_condition"] = {"friction_mae": metrics.finite_mae(
            _prior_lookup(prior, test["label"], test["condition"]), test["friction"])}
        if outs[3].shape[1]:
            out["prior_predicted_class_condition"] = {"friction_mae": metrics.finite_mae(
                _prior_lookup(prior, model_cls, outs[3].argmax(1)), test["friction"])}
    return out


def brightness_report(with_meta: Outputs, without: Outputs, data: Arrays, ctx: np.ndarray) -> Json:
    """How much of the brightness gap the metadata closes, and how much brightness each
    part of it carries.

    gap_recovered = (MSE without metadata - MSE with) / (MSE without - best-gain MSE
    without). The probe regresses the log2 best gain of the no-metadata predictions on
    (quadratic features of) each context part, fitted on the even and scored on the odd
    patches: R^2 = the share of the brightness error that part could explain.
    """
    true = data["spectrum"]
    p0 = without[0]
    g = np.log2(np.maximum(1e-6, (p0 * true).sum(1) / np.maximum(1e-12, (p0 * p0).sum(1))))
    m_with, m_without = metrics.spectral_mse(with_meta[0], true), metrics.spectral_mse(p0, true)
    oracle = best_gain_mse(p0, true)
    parts = {"exposure": [0], "white_balance": [1, 2], "exposure_and_white_balance": [0, 1, 2]}
    probe = {}
    fit_i, test_i = np.arange(len(g)) % 2 == 0, np.arange(len(g)) % 2 == 1
    for name, cols in parts.items():
        x = ctx[:, cols].astype(np.float64)
        feats = [np.ones(len(x)), *x.T] + [x[:, i] * x[:, j] for i in range(len(cols)) for j in range(i, len(cols))]
        f = np.stack(feats, 1)
        coef, *_ = np.linalg.lstsq(f[fit_i], g[fit_i], rcond=None)
        res = g[test_i] - f[test_i] @ coef
        probe[name] = float(1.0 - res.var() / max(1e-12, g[test_i].var()))
    return {"spectral_mse_with_metadata": m_with, "spectral_mse_without_metadata": m_without,
            "best_gain_mse_without_metadata": oracle, "best_gain_mse_with_metadata": best_gain_mse(with_meta[0], true),
            "gap_recovered": (m_without - m_with) / max(1e-12, m_without - oracle),
            "log2_best_gain_sd_without_metadata": float(g.std()),
            "probe_r2": probe}


def held_mask(data: Arrays, man: Json) -> np.ndarray:
    """Patches of classes whose test surfaces are independent of the train ones."""
    held = [i for i, c in enumerate(man["classes"]) if man.get("held_out", {}).get(c, True)]
    return np.isin(data["label"], held)


def flat_metrics(own: Json, lofo_result: Json | None, own_no_meta: Json | None = None) -> Json:
    """The `terraspec.metrics` keys: test_* from the own split, lofo_* as fold means,
    test_no_metadata_* from the own split without camera metadata, demo_family_* from the
    demo family's patches, and the same prefixes with `boosting_` / `oracle_` for the
    reference baselines."""
    out = {f"test_{k}": (None if own.get(k) is None else round(float(own[k]), 5)) for k in FLAT}
    if own_no_meta:
        out.update({f"test_no_metadata_{k}": (None if own_no_meta.get(k) is None else round(float(own_no_meta[k]), 5))
                    for k in FLAT})
    if lofo_result:
        for k in FLAT:
            v = lofo.fold_mean(lofo_result, k)
            out[f"lofo_{k}"] = None if np.isnan(v) else round(v, 5)
    demo = own.get("demo")
    if demo:
        out.update({f"demo_family_{k}": _rounded(demo.get(k)) for k in ("accuracy", *FLAT)})
    sources = (("test", own.get("baselines", {})), ("demo_family", own.get("demo_baselines", {})))
    for prefix, found in sources:
        for name, key in BASELINE_KEYS.items():
            out.update({f"{prefix}_{name}_{k}": _rounded(found.get(key, {}).get(k)) for k in BASELINE_FIGURES})
    folds = [f["baselines"] for f in (lofo_result or {}).get("folds", {}).values() if "baselines" in f]
    for name, key in BASELINE_KEYS.items():
        for k in BASELINE_FIGURES if folds else ():
            out[f"lofo_{name}_{k}"] = _rounded(float(np.mean([f[key][k] for f in folds])))
    return out


#: The reference baselines' short names in the flat figures, and their report keys.
BASELINE_KEYS = {"boosting": "hand_features_boosting", "oracle": "oracle_true_spectrum"}
#: The figures each baseline reports.
BASELINE_FIGURES = ("macro_f1", "accuracy", "condition_accuracy", "class_ece", "condition_ece")


def _rounded(v: object) -> float | None:
    return None if v is None else round(float(v), 5)  # type: ignore[arg-type]


def _by_family(pred: Predictor, data: Arrays, man: Json, split: str) -> Json:
    out: Json = {}
    if "family" not in data:  # VAST has no render families
        return out
    for fi, name in enumerate(man["family_order"]):
        m = data["family"] == fi
        if m.any():
            d = select(data, m)
            out[name] = score(predict_all(pred, d["rgb"], _ctx(pred, d), desc=f"{split} {name}"), d,
                              man["classes"], man["conditions"])
    return out


def _ctx(pred: Predictor, data: Arrays, valid: bool = True) -> np.ndarray | None:
    """The model's context for `data` (None for v1 models or data without camera metadata)."""
    if not pred.context_fields or "exposure_s" not in data:
        return None
    return pred.context(data, valid)


def _novelty(pred_info: Json | None, test_spec: np.ndarray, unseen_spec: np.ndarray) -> Json | None:
    from terraspec_train.calibrate import auroc, novelty_score

    if not pred_info:
        return None
    t, u = novelty_score(test_spec, pred_info), novelty_score(unseen_spec, pred_info)
    return {"test_score_median": float(np.median(t)), "unseen_score_median": float(np.median(u)),
            "test_share_above_0.99": float(np.mean(t > 0.99)), "unseen_share_above_0.99": float(np.mean(u > 0.99)),
            "auroc_unseen_vs_test": auroc(t, u)}


def reference_baselines(root: Path, man: Json, train: Arrays, test: Arrays, rep: Json, lofo_result: Json | None,
                        also_exclude: str = "") -> None:
    """Fit the hand-feature boosting and the true-spectrum oracle on the training split and
    score them on the test split (`rep["baselines"]`) and the demo family
    (`rep["demo_baselines"]`); for each leave-one-family-out fold F, fit them without F
    (and the families `also_exclude` names, as the fold's model) and score them on F's
    test patches (`lofo_result["folds"][F]["baselines"]`)."""
    classes, conds = man["classes"], man["conditions"]
    print("evaluate: hand features and the true-spectrum oracle (features cached in the dataset directory)")
    train_x, test_x = split_features(root, "train", train["rgb"]), split_features(root, "test", test["rgb"])
    fitted = Baselines.fit(train, train_x)
    rep["baselines"].update(fitted.score(test, test_x, classes, conds))
    if (root / "demo.npz").exists():
        demo = load_split(root, "demo")
        held = held_mask(demo, man)
        demo_x = split_features(root, "demo", demo["rgb"])[held]
        rep["demo_baselines"] = fitted.score(select(demo, held), demo_x, classes, conds)
    for fam, fold in (lofo_result or {}).get("folds", {}).items():
        keep = outside_families(train["family"], ",".join(filter(None, (fam, also_exclude))))
        on_f = test["family"] == family_index(fam)
        fold_fit = Baselines.fit(select(train, keep), train_x[keep])
        fold["baselines"] = fold_fit.score(select(test, on_f), test_x[on_f], classes, conds)


def evaluate(model_path: Path, data_root: Path, out: Path, threads: int = 2, lofo_dir: Path | None = None,
             lofo_minutes: float = lofo.FOLD_MINUTES, lofo_epochs: int = lofo.FOLD_EPOCHS,
             lofo_recipe: str = "fit", lofo_init_from: str = "", lofo_precision: str = "fp32",
             lofo_also_exclude: str = "", lofo_samples: int = 0) -> Json:
    """Evaluate a model; writes out/metrics.json, report.md, PNGs; returns the result."""
    pred = load_predictor(model_path, threads)
    man = ensure_data(data_root, pred)
    classes, conds = man["classes"], man["conditions"]
    train, test_all, uns = (load_split(data_root, s) for s in ("train", "test", "unseen"))
    held = held_mask(test_all, man)
    test = select(test_all, held)
    outs = predict_all(pred, test["rgb"], _ctx(pred, test), desc="test")
    rep = score(outs, test, classes, conds)
    info = contract.validate_file(model_path) if model_path.suffix == ".onnx" else None
    prior = np.asarray(info.friction_prior) if info is not None and info.friction_prior else None
    rep["baselines"] = _baselines(train, test, outs, classes, conds, prior)
    no_meta = None
    if pred.context_fields:
        outs0 = predict_all(pred, test["rgb"], _ctx(pred, test, False), desc="test, no metadata")
        no_meta = score(outs0, test, classes, conds)
        rep["no_metadata"] = no_meta
        ctx = pred.context(test)
        assert ctx is not None  # a model with context fields has a context
        rep["brightness"] = brightness_report(outs, outs0, test, ctx)
    not_held = select(test_all, ~held)
    rep["not_held_out"] = (score(predict_all(pred, not_held["rgb"], _ctx(pred, not_held), desc="not held out"),
                                 not_held, classes, conds) if len(not_held["label"]) else None)
    rep["families"] = _by_family(pred, test, man, "test")
    if (data_root / "demo.npz").exists():
        demo = load_split(data_root, "demo")
        demo = select(demo, held_mask(demo, man))
        rep["demo"] = score(predict_all(pred, demo["rgb"], _ctx(pred, demo), desc="demo"), demo, classes, conds)
        if pred.context_fields:
            rep["demo_no_metadata"] = score(predict_all(pred, demo["rgb"], _ctx(pred, demo, False),
                                                        desc="demo, no metadata"), demo, classes, conds)
    u_spec, u_logits, _, _ = predict_all(pred, uns["rgb"], _ctx(pred, uns), desc="unseen")
    protos = np.asarray(man["class_prototypes"])
    rep["unseen_spectral_mse"] = metrics.spectral_mse(u_spec, uns["spectrum"])
    rep["unseen"] = report.unseen_report(u_spec, u_logits.argmax(1), uns, man["unseen_classes"], classes, protos)
    rep["novelty_angle_deg"] = {"test": report.novelty(outs[0], protos), "unseen": report.novelty(u_spec, protos)}
    rep["novelty"] = _novelty(info.novelty if info is not None else None, outs[0], u_spec)
    lofo_result = None
    if lofo_dir is not None:
        lofo_result = lofo.run_lofo(data_root, test, lofo_dir, lambda o, d: score(o, d, classes, conds),
                                    lofo_minutes, lofo_epochs, threads, lofo_recipe, lofo_init_from,
                                    lofo_precision, also_exclude=lofo_also_exclude, samples=lofo_samples)
    reference_baselines(data_root, man, train, test, rep, lofo_result, lofo_also_exclude)
    result = {"model": str(model_path), "kind": pred.kind, "contract": pred.version, "dataset_hash": man["hash"],
              "model_dataset": pred.dataset, "n_test": len(test["label"]), "n_unseen": len(uns["label"]),
              "held_out": man.get("held_out", {}), "surfaces": man.get("surfaces", {}),
              "headline": flat_metrics(rep, lofo_result, no_meta), "model_report": rep, "lofo": lofo_result}
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(result, indent=1) + "\n")
    base = rep["baselines"]["nearest_class"]
    plots.write_all(out, man, test, uns, (outs[0], outs[1].argmax(1)), (u_spec, u_logits.argmax(1)), rep, base)
    text = report.markdown(result, man)
    (out / "report.md").write_text(text)
    print(text)
    return result
