"""Leave-one-family-out: for each training family F, train without F and score on F.

This is the project's stand-in for an unknown real camera. Three fold recipes:

- ``fit``: the `cell` recipe trained by `fit` without F for at most FOLD_MINUTES of wall
  clock and FOLD_EPOCHS epochs (optionally warm-started with ``init_from``);
- ``freeze-stem``: as the shipped model's second stage: `fit --freeze-stem` from
  ``init_from`` (stem, dense block 1 and transition 1 frozen, their output cached for 4
  rotations/flips; dense block 2 and every head trained) without F, lr 5e-4, for at most
  FOLD_MINUTES / FOLD_EPOCHS;
- ``frozen``: the trunk of ``init_from`` (the shipped v1 model's, which saw none of the v2
  families) is frozen, its features of every training and validation patch are computed
  once, and every head (spectral, both classifiers, condition, friction) is trained on
  them without F for ``epochs`` epochs (no augmentation). Each head sees many epochs in
  minutes, so the comparison of heads -- above all the two material classifiers -- is
  made at convergence, on a trunk that did not see F.

Every fold calibrates its friction variance on its own validation patches (F excluded),
as export does, and reports its score on F's test patches and, at equal training, on
the other families' test patches; both material classifiers are scored on F
(`classifier_comparison`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from terraspec_train import metrics, transfer
from terraspec_train.aliases import Json
from terraspec_train.context import DROP_PROB, context_arrays, fixed_drop_mask
from terraspec_train.data.families import family_index
from terraspec_train.data.generate import load_split, outside_families, select, without_families
from terraspec_train.data.manifest import read_manifest
from terraspec_train.model import RSNet
from terraspec_train.predict import Outputs, load_predictor, predict_all, torch_outputs
from terraspec_train.train import FitConfig, fit, joint_loss, load_checkpoint, lr_at, warm_start

FOLD_MINUTES = 4.0
FOLD_EPOCHS = 3
FROZEN_EPOCHS = 30
FREEZE_STEM_LR = 5e-4  # as the shipped model's second stage
DONE = "done.json"
ALL = "all"  # the frozen recipe on every family (the equal-training own-split reference)


def train_fold(data: Path, out: Path, family: str, minutes: float, epochs: int, threads: int,
               seed: int = 0, init_from: str = "", precision: str = "fp32", freeze_stem: bool = False,
               lr: float = 1e-3, samples: int = 0) -> Path:
    """Train the `fit` fold without `family` unless out/done.json says it is finished; returns
    best.pt. A finished fold whose done.json has no temperatures (trained before model v3)
    is calibrated now, its training kept."""
    if not (out / DONE).exists():
        torch.manual_seed(seed)
        state = fit(FitConfig(data=str(data), out=str(out), epochs=epochs, batch_size=64, lr=lr, seed=seed,
                              max_minutes=minutes, max_samples=samples, threads=threads, device="cpu",
                              exclude_family=family, init_from=init_from, precision=precision,
                              freeze_stem=freeze_stem))
        model, ck = load_checkpoint(out / "best.pt")
        _, temps = _calibrate_and_save(model, data, family, out / "best.pt", ck)
        recipe = "freeze-stem" if freeze_stem else "fit"
        (out / DONE).write_text(json.dumps({"recipe": recipe, "excluded_family": family, "minutes": minutes,
                                            "samples_budget": samples, "epochs": epochs, "init_from": init_from,
                                            "precision": precision, "lr": lr, "state": state,
                                            "temperatures": temps}, indent=1) + "\n")
    done = json.loads((out / DONE).read_text())
    if "temperatures" not in done:
        model, ck = load_checkpoint(out / "best.pt")
        _, done["temperatures"] = _calibrate_and_save(model, data, family, out / "best.pt", ck, friction=False)
        (out / DONE).write_text(json.dumps(done, indent=1) + "\n")
    return out / "best.pt"


def _calibrate_and_save(model: RSNet, data: Path, family: str, path: Path, ck: Json, friction: bool = True
                        ) -> tuple[float, Json]:
    """Set the friction variance offset (unless not `friction`: a fold calibrated before) and
    the class and condition temperatures from the fold's validation patches (without the
    families `family` names, comma-separated); rewrite `path`. Returns (offset added,
    {"class", "condition"} temperatures)."""
    from terraspec_train.calibrate import calibrate_temperatures, logvar_offset

    val = load_split(data, "val")
    if family != ALL:
        val = without_families(val, family)
    ctx = context_arrays(val, model.context_reference, fixed_drop_mask(len(val["label"])))
    outputs = torch_outputs(model, val["rgb"], ctx)
    fr = outputs["friction"]
    off = logvar_offset(fr[:, 0], fr[:, 1], val["friction"]) if friction else 0.0
    with torch.no_grad():
        model.logvar_offset += off
    found = calibrate_temperatures(model, outputs, val)
    ck = dict(ck, model=model.state_dict(), model_config=model.config())
    torch.save(ck, path)
    return off, {"class": found["class_temperature"], "condition": found["condition_temperature"]}


@torch.no_grad()
def trunk_features(model: RSNet, rgb: np.ndarray, batch: int = 128) -> np.ndarray:
    """Fused trunk features (float16) of uint8 NHWC patches, eval mode."""
    model.eval()
    parts = []
    for i in range(0, len(rgb), batch):
        x = torch.from_numpy(np.ascontiguousarray(rgb[i:i + batch])).permute(0, 3, 1, 2).float() / 255.0
        parts.append(model.features(x).to(torch.float16).numpy())
    return np.concatenate(parts)


def _features(out: Path, model: RSNet, data: Path, split: str) -> np.ndarray:
    path = out / f"features-{split}.npy"
    if not path.exists():
        t0 = time.time()
        f = trunk_features(model, load_split(data, split)["rgb"])
        np.save(path.with_suffix(".tmp.npy"), f)
        path.with_suffix(".tmp.npy").replace(path)
        print(f"lofo: trunk features of {split} ({len(f)} patches) in {time.time() - t0:.0f} s", flush=True)
    feats: np.ndarray = np.load(path)
    return feats


def _head_tensors(arr: dict[str, np.ndarray], feats: np.ndarray, ref: float) -> dict[str, torch.Tensor]:
    return {"fused": torch.from_numpy(feats), "spectrum": torch.from_numpy(arr["spectrum"]),
            "label": torch.from_numpy(arr["label"].astype(np.int64)),
            "condition": torch.from_numpy(arr["condition"].astype(np.int64)),
            "friction": torch.from_numpy(arr["friction"]), "context": torch.from_numpy(context_arrays(arr, ref))}


def _head_loss(model: RSNet, t: dict[str, torch.Tensor], idx: torch.Tensor, keep: torch.Tensor
               ) -> tuple[torch.Tensor, dict[str, float]]:
    out = model.heads(t["fused"][idx].float(), t["context"][idx] * keep)
    return joint_loss(out, t["spectrum"][idx], t["label"][idx], t["friction"][idx], t["condition"][idx])


def train_fold_frozen(data: Path, out: Path, family: str, init_from: str, epochs: int = FROZEN_EPOCHS,
                      threads: int = 2, seed: int = 0, batch: int = 128, lr: float = 1e-3,
                      also_exclude: str = "") -> Path:
    """Train every head on the frozen trunk of `init_from` without `family` (ALL: none
    left out) nor the families `also_exclude` names, unless out/family/done.json exists;
    returns that fold's best.pt."""
    fold = out / family
    if (fold / DONE).exists():
        return fold / "best.pt"
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    man = read_manifest(data)
    from terraspec_train.context import reference_exposure
    from terraspec_train.model import build_model

    model = build_model("cell", len(man["wavelengths_nm"]), len(man["classes"]), man["classes"],
                        man["conditions"])
    warm_start(model, Path(init_from))
    out.mkdir(parents=True, exist_ok=True)
    fold.mkdir(parents=True, exist_ok=True)
    tr_arr, va_arr = load_split(data, "train"), load_split(data, "val")
    tr_f, va_f = _features(out, model, data, "train"), _features(out, model, data, "val")
    names = ",".join(filter(None, ("" if family == ALL else family, also_exclude)))
    mt, mv = outside_families(tr_arr["family"], names), outside_families(va_arr["family"], names)
    tr_arr, va_arr, tr_f, va_f = select(tr_arr, mt), select(va_arr, mv), tr_f[mt], va_f[mv]
    ref = reference_exposure(tr_arr)
    model.context_reference = ref
    tr, va = _head_tensors(tr_arr, tr_f, ref), _head_tensors(va_arr, va_f, ref)
    for p in model.trunk.parameters():
        p.requires_grad_(False)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=lr)
    cfg = FitConfig(data=str(data), out=str(fold), lr=lr, epochs=epochs)
    gen = torch.Generator().manual_seed(seed)
    n = len(tr["label"])
    steps = math.ceil(n / batch)
    vkeep = torch.from_numpy(fixed_drop_mask(len(va["label"]))).float()[:, None]
    best, hist, t0 = float("inf"), [], time.time()
    for ep in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for s, i in enumerate(range(0, n, batch)):
            for g in opt.param_groups:
                g["lr"] = lr_at(cfg, (ep + s / steps) / epochs)
            idx = perm[i:i + batch]
            keep = (torch.rand(len(idx), generator=gen) >= DROP_PROB).float()[:, None]
            loss, _ = _head_loss(model, tr, idx, keep)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        with torch.no_grad():
            vi = torch.arange(len(va["label"]))
            vloss, parts = _head_loss(model, va, vi, vkeep)
        rec = {"epoch": ep + 1, "val_loss": float(vloss), **{f"val_{k}": v for k, v in parts.items()},
               "seconds": round(time.time() - t0, 1)}
        hist.append(rec)
        print(f"lofo: frozen fold {family} epoch {ep + 1}/{epochs} val loss {float(vloss):.4f} "
              f"mse {parts['mse']:.5f} ({rec['seconds']:.0f} s)", flush=True)
        if float(vloss) < best:
            best = float(vloss)
            torch.save({"model": model.state_dict(), "model_config": model.config(),
                        "state": {"epoch": ep + 1, "best_val": best}, "recipe": "frozen"}, fold / "best.pt")
    model, ck = load_checkpoint(fold / "best.pt")
    off, temps = _calibrate_and_save(model, data, family, fold / "best.pt", ck)
    (fold / "history.jsonl").write_text("".join(json.dumps(r) + "\n" for r in hist))
    (fold / DONE).write_text(json.dumps({"recipe": "frozen", "excluded_family": family, "epochs": epochs,
                                         "init_from": init_from, "best_val": best, "logvar_offset": off,
                                         "temperatures": temps, "train_patches": n,
                                         "seconds": round(time.time() - t0, 1)},
                                        indent=1) + "\n")
    print(f"lofo: frozen fold {family}: best val loss {best:.4f} in {time.time() - t0:.0f} s", flush=True)
    return fold / "best.pt"


def classifier_comparison(best: Path, data: dict[str, np.ndarray], classes: list[str]) -> Json:
    """Macro F1 and accuracy of both material classifiers of a checkpoint on `data`
    (with metadata)."""
    model, _ = load_checkpoint(best)
    ctx = context_arrays(data, model.context_reference)
    o = torch_outputs(model, data["rgb"], ctx)
    lab = data["label"].astype(int)
    out = {}
    for name, key in (("spectrum_only", "class_logits_spectrum"), ("spectrum_texture", "class_logits_trunk")):
        r = metrics.class_report(lab, o[key].argmax(1), classes)
        out[name] = {"macro_f1": r["macro_f1"], "accuracy": r["accuracy"]}
    return out


def run_lofo(data: Path, test: dict[str, np.ndarray], out: Path,
             score: Callable[[Outputs, dict[str, np.ndarray]], Json], minutes: float = FOLD_MINUTES,
             epochs: int = FOLD_EPOCHS, threads: int = 1, recipe: str = "fit", init_from: str = "",
             precision: str = "fp32", with_context: Callable[[dict[str, np.ndarray], bool], np.ndarray] | None = None,
             also_exclude: str = "", samples: int = 0) -> Json:
    """Train every fold on `data` and score it on `test` (the test patches to count,
    e.g. the held-out classes); `score(pred_outputs, arrays)` makes a report dict.

    Every report is of the recipe's model: the fold's validation temperatures times the
    transfer factors fitted on the other folds' held-out validation patches (`transfer`,
    nested), for the heads where they lower the held-out NLL and Brier score on average
    (the decision, also written to `out`/transfer.json for export).

    Returns {"folds": {F: {"held_out": report on F's test patches (with metadata),
    "held_out_no_metadata": the same without, "seen": report on the other families' test
    patches, "held_out_validation_temperature_only" and "held_out_with_both_factors": the
    class and condition probability reports on F's test patches without and with both
    fitted factors, "transfer_fitted": those factors, "transfer": the ones applied,
    "classifier_comparison", "training"}}, "recipe", "minutes", "epochs", "transfer": the
    decision}.
    `also_exclude` names render families every fold leaves out besides its own (e.g.
    "random": the folds without camera randomisation); `samples` caps each `fit` fold's
    training samples (equal compute for two recipes compared, whatever else runs).
    """
    man = read_manifest(data)
    val = load_split(data, "val")
    classes = man["classes"]
    trained: dict[str, Json] = {}
    for fam in man["training_families"]:
        left_out = ",".join(filter(None, (fam, also_exclude)))
        if recipe == "frozen":
            best = train_fold_frozen(data, out, fam, init_from, epochs, threads, also_exclude=also_exclude)
        elif recipe == "freeze-stem":
            best = train_fold(data, out / fam, left_out, minutes, epochs, threads, init_from=init_from,
                              precision=precision, freeze_stem=True, lr=FREEZE_STEM_LR, samples=samples)
        else:
            best = train_fold(data, out / fam, left_out, minutes, epochs, threads, init_from=init_from,
                              precision=precision, samples=samples)
        pred = load_predictor(best, threads)
        is_f = test["family"] == family_index(fam)
        held, seen = select(test, is_f), select(test, ~is_f)
        trained[fam] = {
            "best": best, "held": held, "seen": seen, "validation": transfer.fold_validation(pred, val, fam),
            "outputs": {"held_out": predict_all(pred, held["rgb"], pred.context(held), desc=f"lofo {fam}"),
                        "held_out_no_metadata": predict_all(pred, held["rgb"], pred.context(held, False),
                                                            desc=f"lofo {fam} no metadata"),
                        "seen": predict_all(pred, seen["rgb"], pred.context(seen), desc=f"lofo {fam} seen")}}
    validations = {fam: t["validation"] for fam, t in trained.items()}
    # The recipe's transfer factors, fitted without each fold's family (nested), kept for
    # the heads where they help on average.
    nested = {fam: transfer.factors(validations, leave_out=fam) if len(trained) > 1 else transfer.IDENTITY
              for fam in trained}
    before = {fam: transfer.head_reports(t["outputs"]["held_out"], t["held"]) for fam, t in trained.items()}
    after = {fam: transfer.head_reports(transfer.apply(t["outputs"]["held_out"], nested[fam]), t["held"])
             for fam, t in trained.items()}
    decision = transfer.decide(before, after)
    transfer.write_decision(out, decision)
    folds = {}
    for fam, t in trained.items():
        applied = transfer.restrict(nested[fam], decision)
        truth = {"held_out": t["held"], "held_out_no_metadata": t["held"], "seen": t["seen"]}
        folds[fam] = {part: score(transfer.apply(o, applied), truth[part]) for part, o in t["outputs"].items()}
        folds[fam].update({
            "held_out_validation_temperature_only": before[fam], "held_out_with_both_factors": after[fam],
            "transfer_fitted": nested[fam], "transfer": applied,
            "classifier_comparison": classifier_comparison(t["best"], t["held"], classes),
            "training": json.loads((t["best"].parent / DONE).read_text())})
    return {"folds": folds, "recipe": recipe, "minutes": minutes, "epochs": epochs, "init_from": init_from,
            "also_excluded": also_exclude, "samples": samples, "transfer": decision}


def fold_mean(lofo: Json, key: str, part: str = "held_out") -> float:
    """Mean of one figure over the folds (NaN where a fold lacks it)."""
    vals = [f[part].get(key) for f in lofo["folds"].values()]
    vals = [np.nan if v is None else float(v) for v in vals]
    return float(np.mean(vals)) if vals else float("nan")
