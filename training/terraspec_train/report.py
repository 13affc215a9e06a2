"""The Markdown report of `evaluate` and its unseen-class / novelty figures."""

from __future__ import annotations

import numpy as np

from terraspec_train import metrics

PAPER = {"spectral_mse": "0.0015", "macro_f1": "0.79"}
TARGETS = {"spectral_mse": "<= 0.0015", "macro_f1": ">= 0.90", "friction_mae": "<= 0.05",
           "friction_coverage_2sigma": "0.90-0.98"}
ROW = ("spectral_mse", "macro_f1", "friction_mae", "friction_coverage_2sigma", "friction_interval_width_median")


def unseen_report(spec: np.ndarray, cls: np.ndarray, data: dict[str, np.ndarray], unseen: list[str],
                  classes: list[str], prototypes: np.ndarray) -> dict:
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


def _f(v: object, nd: int = 5) -> str:
    return "-" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{float(v):.{nd}f}"


def _row(name: str, r: dict) -> str:
    return f"| {name} | {r.get('n', '-')} | " + " | ".join(_f(r.get(k)) for k in ROW) + " |"


_HEAD = ["| set | n | spectral MSE | macro F1 | friction MAE | ±2σ coverage | ±2σ width (median) |",
         "| --- | --- | --- | --- | --- | --- | --- |"]


def lofo_table(lofo: dict) -> list[str]:
    """Per fold: the model trained without F on F, and on the families it saw."""
    lines = [f"Leave-one-family-out: each fold trains the `cell` recipe from scratch without family F for "
             f"at most {lofo['minutes']:g} min / {lofo['epochs']} epochs, then scores F's test patches "
             f"(held out) and the other families' test patches (seen).", "",
             "| held-out family F | n | spectral MSE on F | macro F1 on F | friction MAE on F | ±2σ coverage on F "
             "| ±2σ width on F | spectral MSE, seen families | macro F1, seen families | samples trained |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for fam, f in lofo["folds"].items():
        h, s = f["held_out"], f["seen"]
        lines.append(f"| {fam} | {h['n']} | " + " | ".join(_f(h.get(k)) for k in ROW) +
                     f" | {_f(s['spectral_mse'])} | {_f(s['macro_f1'])} | {f['training']['state']['samples']} |")
    mean = {k: np.mean([f["held_out"][k] for f in lofo["folds"].values()]) for k in ROW}
    lines.append("| **mean** | - | " + " | ".join(_f(mean[k]) for k in ROW) + " | "
                 + _f(np.mean([f["seen"]["spectral_mse"] for f in lofo["folds"].values()])) + " | "
                 + _f(np.mean([f["seen"]["macro_f1"] for f in lofo["folds"].values()])) + " | - |")
    return lines


def _conditions(rep: dict) -> list[str]:
    q = rep["baselines"]["quadratic_rgb"]["per_condition"]
    lines = ["| condition | n | spectral MSE | friction MAE | quadratic mean-RGB spectral MSE |",
             "| --- | --- | --- | --- | --- |"]
    for c, v in rep["per_condition"].items():
        lines.append(f"| {c} | {v['n']} | {_f(v['spectral_mse'])} | {_f(v['friction_mae'], 4)} | "
                     f"{_f(q.get(c, {}).get('spectral_mse'))} |")
    return lines


def _surfaces(result: dict, classes: list[str]) -> list[str]:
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


def markdown(result: dict, man: dict) -> str:
    """The report.md text (also printed by evaluate)."""
    rep, classes = result["model_report"], man["classes"]
    b = rep["baselines"]
    held = [c for c in classes if result["held_out"].get(c, True)]
    lines = [f"# Evaluation of `{result['model']}` ({result['kind']})", "",
             f"Dataset generator v{man['generator_version']}, seed {man['seed']}, hash `{man['hash'][:12]}`; "
             f"{result['n_test']} test patches of the held-out classes ({', '.join(held)}).", ""]
    if result.get("lofo"):
        lines += ["## Leave-one-family-out", ""] + lofo_table(result["lofo"]) + [""]
    lines += ["## Own test split (training families, held-out surfaces)", "", *_HEAD, _row("RS-Net", rep),
              _row("baseline: nearest class by mean RGB", b["nearest_class"]),
              f"| baseline: quadratic mean-RGB regression | {rep['n']} | {_f(b['quadratic_rgb']['spectral_mse'])} "
              "| - | - | - | - |",
              f"| friction lookup, true class + true condition | {rep['n']} | - | - | "
              f"{_f(b['lookup_true_class']['friction_mae'])} | - | - |",
              f"| friction lookup, predicted class + true condition | {rep['n']} | - | - | "
              f"{_f(b['lookup_predicted_class']['friction_mae'])} | - | - |",
              f"| paper (VAST) / target | - | {PAPER['spectral_mse']} / {TARGETS['spectral_mse']} | "
              f"{PAPER['macro_f1']} / {TARGETS['macro_f1']} | - / {TARGETS['friction_mae']} | "
              f"- / {TARGETS['friction_coverage_2sigma']} | - |", "",
             "Condition accuracy: not measured (the model has no condition head; `test_condition_accuracy` "
             "is null).", "", "### Per condition", "", *_conditions(rep), "",
             "### Per render family (test split) and the demo family", "", *_HEAD]
    lines += [_row(name, r) for name, r in rep["families"].items()]
    if rep.get("demo"):
        lines.append(_row(f"demo family `{man.get('demo_family', 'demo')}` (never trained on)", rep["demo"]))
    lines += ["", "### Independent surfaces per class", "", *_surfaces(result, classes), ""]
    if rep.get("not_held_out"):
        nh = rep["not_held_out"]
        lines += [f"Not held out ({', '.join(c for c in classes if c not in held)}; in-sample spectra, flattering): "
                  f"spectral MSE {_f(nh['spectral_mse'])}, accuracy {_f(nh['accuracy'], 3)} on {nh['n']} patches.",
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
    lines += ["", f"Mean angle to the nearest class prototype: test {nov['test']:.2f} deg, "
              f"unseen {nov['unseen']:.2f} deg.", "", "`terraspec.metrics` keys: "
              + ", ".join(f"`{k}` {_f(v)}" for k, v in result["headline"].items()), "",
              "![confusion](confusion.png) ![baseline confusion](confusion-baseline.png)", "",
              "![spectra](spectra.png)", "", "![unseen spectra](unseen-spectra.png)", "",
              "![per-band RMSE](band-rmse.png)", ""]
    return "\n".join(lines)
