"""The Markdown report of `evaluate` and its unseen-class / novelty figures."""

from __future__ import annotations

import numpy as np

from terraspec_train import metrics
from terraspec_train.aliases import Json

PAPER = {"spectral_mse": "0.0015", "macro_f1": "0.79"}
TARGETS = {"spectral_mse": "<= 0.0015", "macro_f1": ">= 0.90", "condition_accuracy": ">= 0.95",
           "friction_mae": "<= 0.05", "friction_coverage_2sigma": "0.90-0.98"}
ROW = ("spectral_mse", "macro_f1", "condition_accuracy", "friction_mae", "friction_coverage_2sigma",
       "friction_interval_width_median")


def unseen_report(spec: np.ndarray, cls: np.ndarray, data: dict[str, np.ndarray], unseen: list[str],
                  classes: list[str], prototypes: np.ndarray) -> Json:
    """Per unseen class: MSE, the known class it is mostly taken for, nearest prototype."""
    out = {}
    for u, name in enumerate(unseen):
        m = data["label"] == u
        if not m.any():
            continue
        counts = np.bincount(cls[m], minlength=len(classes))
        mean_pred = spec[m].mean(0, keepdims=True)
        ang = metrics.spectral_angle_deg(np.repeat(mean_pred, len(classes), 0), prototypes)
        out[name] = {"n": int(m.sum()), "spectral_mse": metrics.spectral_mse(spec[m], data["spectrum"][m]),
                     "predicted_as": {classes[i]: round(float(counts[i] / m.sum()), 3)
                                      for i in np.argsort(-counts)[:3] if counts[i]},
                     "nearest_prototype": classes[int(ang.argmin())],
                     "nearest_prototype_angle_deg": float(ang.min())}
    return out


def novelty(spec: np.ndarray, prototypes: np.ndarray) -> float:
    """Mean angle (deg) from each predicted spectrum to its nearest class prototype."""
    angs = np.stack([metrics.spectral_angle_deg(spec, np.repeat(p[None], len(spec), 0)) for p in prototypes], 1)
    return float(angs.min(1).mean())


def _f(v: float | None, nd: int = 5) -> str:
    return "-" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{float(v):.{nd}f}"


def _row(name: str, r: Json) -> str:
    return f"| {name} | {r.get('n', '-')} | " + " | ".join(_f(r.get(k)) for k in ROW) + " |"


_HEAD = [("| set | n | spectral MSE | macro F1 | condition accuracy | friction MAE | ±2σ coverage "
         "| ±2σ width (median) |"),
         "| --- | --- | --- | --- | --- | --- | --- | --- |"]


def _samples(training: Json) -> str:
    if "state" in training:
        return str(training["state"].get("samples", "-"))
    return f"{training.get('train_patches', '-')} x {training.get('epochs', '-')} ep"


def _transfer_table(lofo: Json) -> list[str]:
    """Per fold: the transfer factors fitted on the other folds and the held-out family's
    calibration with the validation temperatures only and with the factors."""
    folds = [(fam, f) for fam, f in lofo["folds"].items() if "transfer" in f]
    if not folds:
        return []
    lines = ["", ("Calibration for an unseen camera (`transfer`): each fold's temperatures times factors fitted on "
                  "the other folds' validation patches of their own held-out family; ECE / NLL / Brier on F, "
                  "validation temperatures only → with the factors:"), "",
             "| held-out family F | factors (class, condition) | class ECE | class NLL | class Brier | condition ECE "
             "| condition NLL | condition Brier |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for fam, f in folds:
        before, after, t = f["held_out_validation_temperature_only"], f["held_out"], f["transfer"]
        cells = [f"{_f(before.get(head, {}).get(k))} → {_f(after.get(f'{head}_{k}'))}"
                 for head in ("class", "condition") for k in ("ece", "nll", "brier")]
        lines.append(f"| {fam} | {t['class']:.3f}, {t['condition']:.3f} | " + " | ".join(cells) + " |")
    return lines


def lofo_table(lofo: Json) -> list[str]:
    """Per fold: the model trained without F on F (with and without metadata), on the
    families it saw, and both material classifiers on F."""
    if lofo.get("recipe") == "frozen":
        intro = (f"Leave-one-family-out, frozen-trunk recipe: the trunk of `{lofo.get('init_from')}` (the shipped "
                 f"v1 model's, trained on generator v1 only) is frozen and every head is trained without family F "
                 f"for {lofo['epochs']} epochs on its features; scored on F's test patches (held out) and on the "
                 "other families' test patches (seen).")
    elif lofo.get("recipe") == "freeze-stem":
        intro = (f"Leave-one-family-out, freeze-stem recipe (the shipped model's second stage): each fold starts "
                 f"from `{lofo.get('init_from')}`, freezes its stem, dense block 1 and transition 1, and trains "
                 f"dense block 2 and every head without family F for at most {lofo['minutes']:g} min / "
                 f"{lofo['epochs']} epochs; scored on F's test patches (held out) and on the other families' "
                 "test patches (seen).")
    else:
        intro = (f"Leave-one-family-out: each fold trains the `cell` recipe without family F for at most "
                 f"{lofo['minutes']:g} min / {lofo['epochs']} epochs, then scores F's test patches (held out) and "
                 "the other families' test patches (seen).")
    folds = lofo["folds"].values()
    lines = [intro, "",
             ("| held-out family F | n | spectral MSE on F | macro F1 on F | condition accuracy on F "
             "| friction MAE on F "
             "| ±2σ coverage on F | ±2σ width on F | spectral MSE on F, no metadata | spectral MSE, seen families "
             "| macro F1, seen families | training |"),
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for fam, f in lofo["folds"].items():
        h, s = f["held_out"], f["seen"]
        nm = f.get("held_out_no_metadata", {})
        lines.append(f"| {fam} | {h['n']} | " + " | ".join(_f(h.get(k)) for k in ROW) +
                     f" | {_f(nm.get('spectral_mse'))} | {_f(s['spectral_mse'])} | {_f(s['macro_f1'])} "
                     f"| {_samples(f['training'])} |")

    def mean(part: str, k: str) -> float:
        v = [f.get(part, {}).get(k) for f in folds]
        return float(np.mean([np.nan if x is None else x for x in v]))

    lines.append("| **mean** | - | " + " | ".join(_f(mean("held_out", k)) for k in ROW) + " | "
                 + _f(mean("held_out_no_metadata", "spectral_mse")) + " | " + _f(mean("seen", "spectral_mse"))
                 + " | " + _f(mean("seen", "macro_f1")) + " | - |")
    lines += _transfer_table(lofo)
    if all("classifier_comparison" in f for f in folds):
        lines += ["", "Material classifiers on the held-out family (same trunk and spectrum, trained side by side):",
                  "",
                  ("| held-out family F | spectrum only (paper): macro F1 | accuracy | spectrum + trunk texture: "
                  "macro F1 | accuracy |"), "| --- | --- | --- | --- | --- |"]
        for fam, f in lofo["folds"].items():
            c = f["classifier_comparison"]
            lines.append(f"| {fam} | {_f(c['spectrum_only']['macro_f1'], 3)} | {_f(c['spectrum_only']['accuracy'], 3)} "
                         f"| {_f(c['spectrum_texture']['macro_f1'], 3)} | {_f(c['spectrum_texture']['accuracy'], 3)} |")
        cm = {k: {m: float(np.mean([f["classifier_comparison"][k][m] for f in folds]))
                  for m in ("macro_f1", "accuracy")} for k in ("spectrum_only", "spectrum_texture")}
        so = cm["spectrum_only"]
        lines.append(f"| **mean** | {_f(so['macro_f1'], 3)} | {_f(so['accuracy'], 3)} "
                     f"| {_f(cm['spectrum_texture']['macro_f1'], 3)} | {_f(cm['spectrum_texture']['accuracy'], 3)} |")
    return lines


def _conditions(rep: Json) -> list[str]:
    q = rep["baselines"]["quadratic_rgb"]["per_condition"]
    nm = (rep.get("no_metadata") or {}).get("per_condition", {})
    lines = [("| condition | n | spectral MSE | condition accuracy | class accuracy | friction MAE | ±2σ coverage "
             "| spectral MSE, no metadata | condition accuracy, no metadata | quadratic mean-RGB spectral MSE |"),
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c, v in rep["per_condition"].items():
        n = nm.get(c, {})
        lines.append(f"| {c} | {v['n']} | {_f(v['spectral_mse'])} | {_f(v.get('condition_accuracy'), 3)} | "
                     f"{_f(v.get('accuracy'), 3)} | {_f(v['friction_mae'], 4)} | "
                     f"{_f(v.get('friction_coverage_2sigma'), 3)} | {_f(n.get('spectral_mse'))} | "
                     f"{_f(n.get('condition_accuracy'), 3)} | {_f(q.get(c, {}).get('spectral_mse'))} |")
    return lines


def _brightness(rep: Json) -> list[str]:
    br = rep.get("brightness")
    if not br:
        return []
    p = br["probe_r2"]
    return ["### Brightness: what the camera metadata recovers", "",
            (f"Spectral MSE without metadata {_f(br['spectral_mse_without_metadata'])}, with "
            f"{_f(br['spectral_mse_with_metadata'])}; with the best single gain per patch (oracle) "
            f"{_f(br['best_gain_mse_without_metadata'])} (without) / {_f(br['best_gain_mse_with_metadata'])} (with). "
            f"Share of the oracle gap the metadata closes: {_f(br['gap_recovered'], 3)}. The log2 best gain of the "
            f"no-metadata predictions has sd {_f(br['log2_best_gain_sd_without_metadata'], 3)}; share of its "
            f"variance a quadratic regression on each part explains (R², held-out half): exposure "
            f"{_f(p['exposure'], 3)}, white balance {_f(p['white_balance'], 3)}, both "
            f"{_f(p['exposure_and_white_balance'], 3)}."), ""]


def _condition_classes(rep: Json, held: list[str]) -> list[str]:
    pc = rep.get("condition_accuracy_per_class")
    if not pc:
        return ["Condition accuracy: not measured (the model has no condition head).", ""]
    return ["### Condition accuracy per material class (test)", "", "| class | condition accuracy |",
            "| --- | --- |", *[f"| {c} | {pc[c]:.3f} |" for c in held if c in pc], ""]


def _surfaces(result: Json, classes: list[str]) -> list[str]:
    lines = ["| class | surfaces train | val | test | held out |", "| --- | --- | --- | --- | --- |"]
    for c in classes:
        s = result["surfaces"].get(c, {})
        held = result["held_out"].get(c, True)
        if not held:
            note = "no: too few surfaces, excluded from the figures above"
        elif s.get("test", 0) < 3:
            note = f"yes, but only {s.get('test')} test surface(s): a thin estimate"
        else:
            note = "yes"
        lines.append(f"| {c} | {s.get('train', '-')} | {s.get('val', '-')} | {s.get('test', '-')} | {note} |")
    return lines


def _headline(result: Json, classes: list[str]) -> list[str]:
    """The headline table: the model beside the reference baselines on the own split, the
    leave-one-family-out mean and the demo family, with its probabilities' calibration."""
    h = result["headline"]
    unmeasured = [c for c in classes if not result["held_out"].get(c, True)]
    out = ["## Headline: the model against what the data allow", "",
           (f"Not measurable (fewer than 3 independent surfaces, left out of every figure): "
            f"{', '.join(unmeasured) or 'none'}. ECE: 15 equal-width bins, top label, softmax over all classes."), "",
           ("| set | method | macro F1 | accuracy | condition accuracy | class ECE | condition ECE | class NLL "
            "| class Brier |"),
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    methods = (("RS-Net", ""), ("hand features + boosting", "boosting_"), ("oracle: true spectrum", "oracle_"))
    for prefix, label in (("test", "own test split"), ("lofo", "leave-one-family-out mean"),
                          ("demo_family", "demo family (never trained on)")):
        for name, key in methods:
            if h.get(f"{prefix}_{key}macro_f1") is None:
                continue
            cells = [_f(h.get(f"{prefix}_{key}{k}")) for k in ("macro_f1", "accuracy", "condition_accuracy",
                                                               "class_ece", "condition_ece")]
            nll = (_f(h.get(f"{prefix}_class_nll")), _f(h.get(f"{prefix}_class_brier"))) if not key else ("-", "-")
            out.append(f"| {label} | {name} | " + " | ".join([*cells, *nll]) + " |")
    return [*out, ""]


def markdown(result: Json, man: Json) -> str:
    """The report.md text (also printed by evaluate)."""
    rep, classes = result["model_report"], man["classes"]
    b = rep["baselines"]
    held = [c for c in classes if result["held_out"].get(c, True)]
    lines = [f"# Evaluation of `{result['model']}` ({result['kind']})", "",
             (f"Dataset generator v{man['generator_version']}, seed {man['seed']}, hash `{man['hash'][:12]}`; "
             f"{result['n_test']} test patches of the held-out classes ({', '.join(held)})."), ""]
    lines += _headline(result, classes)
    if result.get("lofo"):
        lines += ["## Leave-one-family-out", ""] + lofo_table(result["lofo"]) + [""]
    extra = []
    if rep.get("no_metadata"):
        extra.append(_row("RS-Net, no camera metadata (context all 0)", rep["no_metadata"]))
    for key, label in (("lookup_predicted_class_condition", "friction lookup, predicted class + predicted condition"),
                       ("prior_true_class_condition", "literature prior (range midpoint), true class + condition"),
                       ("prior_predicted_class_condition", "literature prior, predicted class + condition")):
        if key in b:
            extra.append(f"| {label} | {rep['n']} | - | - | - | {_f(b[key]['friction_mae'])} | - | - |")
    lines += ["## Own test split (training families, held-out surfaces)", "", *_HEAD, _row("RS-Net", rep), *extra,
              _row("baseline: nearest class by mean RGB", b["nearest_class"]),
              (f"| baseline: quadratic mean-RGB regression | {rep['n']} | {_f(b['quadratic_rgb']['spectral_mse'])} "
              "| - | - | - | - | - |"),
              (f"| friction lookup (training means), true class + true condition | {rep['n']} | - | - | - | "
              f"{_f(b['lookup_true_class']['friction_mae'])} | - | - |"),
              (f"| friction lookup, predicted class + true condition | {rep['n']} | - | - | - | "
              f"{_f(b['lookup_predicted_class']['friction_mae'])} | - | - |"),
              (f"| paper (VAST) / target | - | {PAPER['spectral_mse']} / {TARGETS['spectral_mse']} | "
              f"{PAPER['macro_f1']} / {TARGETS['macro_f1']} | - / {TARGETS['condition_accuracy']} | "
              f"- / {TARGETS['friction_mae']} | - / {TARGETS['friction_coverage_2sigma']} | - |"), "",
              (f"Spectral MSE after the best single gain per patch (brightness oracle): "
              f"{_f(rep.get('spectral_mse_best_gain'))}."), "",
              *_condition_classes(rep, held), *_brightness(rep), "### Per condition", "", *_conditions(rep), "",
             "### Per render family (test split) and the demo family", "", *_HEAD]
    lines += [_row(name, r) for name, r in rep["families"].items()]
    if rep.get("demo"):
        lines.append(_row(f"demo family `{man.get('demo_family', 'demo')}` (never trained on)", rep["demo"]))
    if rep.get("demo_no_metadata"):
        lines.append(_row("demo family, no camera metadata", rep["demo_no_metadata"]))
    lines += ["", "### Independent surfaces per class", "", *_surfaces(result, classes), ""]
    if rep.get("not_held_out"):
        nh = rep["not_held_out"]
        lines += [(f"Not held out ({', '.join(c for c in classes if c not in held)}; in-sample spectra, flattering): "
                  f"spectral MSE {_f(nh['spectral_mse'])}, accuracy {_f(nh['accuracy'], 3)} on {nh['n']} patches."),
                  ""]
    lines += ["### Per-class accuracy (test)", "", "| class | RS-Net | nearest-class baseline |", "| --- | --- | --- |"]
    for c in held:
        lines.append(f"| {c} | {rep['per_class_accuracy'][c]:.3f} | "
                     f"{b['nearest_class']['per_class_accuracy'][c]:.3f} |")
    lines += ["", "### Unseen classes", "", "| class | n | MSE | taken for | nearest prototype (angle) |",
              "| --- | --- | --- | --- | --- |"]
    for name, u in rep["unseen"].items():
        taken = ", ".join(f"{k} {v:.2f}" for k, v in u["predicted_as"].items())
        lines.append(f"| {name} | {u['n']} | {u['spectral_mse']:.5f} | {taken} | "
                     f"{u['nearest_prototype']} ({u['nearest_prototype_angle_deg']:.1f} deg) |")
    nov = rep["novelty_angle_deg"]
    lines += ["", (f"Mean angle to the nearest class prototype: test {nov['test']:.2f} deg, "
              f"unseen {nov['unseen']:.2f} deg.")]
    ns = rep.get("novelty")
    if ns:
        lines += ["", (f"Calibrated novelty score (`terraspec.novelty`): median test {ns['test_score_median']:.3f}, "
                  f"unseen {ns['unseen_score_median']:.3f}; share above 0.99: test {ns['test_share_above_0.99']:.3f}, "
                  f"unseen {ns['unseen_share_above_0.99']:.3f}; "
                  f"AUROC unseen vs test {ns['auroc_unseen_vs_test']:.3f}.")]
    lines += ["", "`terraspec.metrics` keys: "
              + ", ".join(f"`{k}` {_f(v)}" for k, v in result["headline"].items()), "",
              "![confusion](confusion.png) ![baseline confusion](confusion-baseline.png)", "",
              "![spectra](spectra.png)", "", "![unseen spectra](unseen-spectra.png)", "",
              "![per-band RMSE](band-rmse.png)", ""]
    return "\n".join(lines)
