"""Calibration for cameras the model never saw: temperature factors fitted on the
leave-one-family-out folds.

A model's temperatures are fitted on validation patches of its own render families; on a
family it never saw it is more confident than it is right (every fold of model v3 was).
Each leave-one-family-out fold F never saw F, so its outputs on F's *validation* patches
show what an unseen camera does to its probabilities, without touching a test patch. One
factor per head, s = the temperature minimising the negative log-likelihood of the pooled
folds' logits / s (`calibrate.fit_temperature`), multiplies the model's validation
temperature. `evaluate --lofo` scores each fold with the factors fitted on the *other*
folds (nested: no fold's factor saw its family) and keeps a head's factor only where, on
average over the folds, it lowers both the NLL and the Brier score of the held-out family's
test patches (`decide`; written to `transfer.json` beside the folds): one yes-or-no per
head, chosen on the folds' held-out patches, as every recipe choice here is. `export
--transfer-folds` fits the factors on all folds and bakes those of the kept heads into the
graph. Dividing by one number keeps every argmax: accuracy is unchanged.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from terraspec_train.aliases import Json
from terraspec_train.calibrate import fit_temperature
from terraspec_train.context import fixed_drop_mask
from terraspec_train.data.families import family_index
from terraspec_train.data.generate import select
from terraspec_train.metrics import probability_report
from terraspec_train.predict import Outputs, Predictor, load_predictor, predict_all

#: Per head: its index in Outputs and the split's truth array.
HEADS = {"class": (1, "label"), "condition": (3, "condition")}

#: The factors of a recipe with no other fold to fit them on: none.
IDENTITY: Json = {"folds": [], "class": 1.0, "condition": 1.0}

#: The file in a leave-one-family-out directory that says which heads keep their factors.
DECISION = "transfer.json"

#: A fold's held-out validation outputs: per head, (logits [N, K], truth [N]).
FoldValidation = dict[str, tuple[np.ndarray, np.ndarray]]


def fold_validation(pred: Predictor, val: dict[str, np.ndarray], family: str) -> FoldValidation:
    """`pred`'s (the fold that never saw `family`) logits on `family`'s validation patches,
    every fifth without camera metadata as export validates."""
    v = select(val, val["family"] == family_index(family))
    if len(v["label"]) == 0:
        raise ValueError(f"the validation split has no patch of family {family!r}")
    out = predict_all(pred, v["rgb"], pred.context(v, fixed_drop_mask(len(v["label"]))), desc=f"transfer {family}")
    return {head: (out[i], v[truth].astype(int)) for head, (i, truth) in HEADS.items()}


def factors(folds: dict[str, FoldValidation], leave_out: str = "") -> Json:
    """{"class", "condition"} factors fitted on the pooled validation outputs of every fold
    but `leave_out`, and {"folds"}: which ones."""
    used = sorted(f for f in folds if f != leave_out)
    if not used:
        raise ValueError(f"no fold to fit the transfer factors on (folds {sorted(folds)}, leaving out {leave_out!r})")
    found: Json = {"folds": used}
    for head in HEADS:
        logits = np.concatenate([folds[f][head][0] for f in used])
        truth = np.concatenate([folds[f][head][1] for f in used])
        found[head] = fit_temperature(logits, truth) if logits.shape[1] > 1 else 1.0
    return found


def decide(before: dict[str, Json], after: dict[str, Json]) -> Json:
    """Which heads the recipe keeps the factors of: per head, the mean change over the folds
    of the held-out family's NLL and Brier score (`before` and `after` map each fold to the
    {head: probability report} of its held-out patches without and with its nested
    factors); kept only where both fall, as calibration may not raise either."""
    decision: Json = {}
    for head in HEADS:
        folds = [f for f in before if head in before[f] and head in after[f]]
        nll = float(np.mean([after[f][head]["nll"] - before[f][head]["nll"] for f in folds])) if folds else np.nan
        brier = float(np.mean([after[f][head]["brier"] - before[f][head]["brier"] for f in folds])) if folds else np.nan
        decision[head] = {"kept": bool(nll < 0 and brier < 0), "nll_change": nll, "brier_change": brier,
                          "folds": folds}
    return decision


def restrict(found: Json, decision: Json) -> Json:
    """`found` with the factor of every head `decision` does not keep set to 1."""
    return {**found, **{head: found[head] if decision[head]["kept"] else 1.0 for head in HEADS}}


def write_decision(folds_dir: Path, decision: Json) -> None:
    """Keep `decision` beside the folds, for `export --transfer-folds`."""
    (folds_dir / DECISION).write_text(json.dumps(decision, indent=1) + "\n")


def read_decision(folds_dir: Path) -> Json:
    """The decision `evaluate --lofo` left in `folds_dir`."""
    path = folds_dir / DECISION
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: `evaluate --lofo {folds_dir}` checks on the folds which heads "
                                "the transfer factors help, and writes it")
    decision: Json = json.loads(path.read_text())
    return decision


def head_reports(outputs: Outputs, arrays: dict[str, np.ndarray]) -> Json:
    """{head: ECE, NLL, Brier score and accuracy} of `outputs` on `arrays`, for each head the
    model has (a v1 model has no condition head)."""
    return {head: probability_report(outputs[i], arrays[truth].astype(int)) for head, (i, truth) in HEADS.items()
            if outputs[i].shape[1] > 1}


def apply(outputs: Outputs, found: Json) -> Outputs:
    """`outputs` with the class and condition logits divided by the factors `found`."""
    spectrum, class_logits, friction, condition_logits = outputs
    return spectrum, class_logits / found["class"], friction, condition_logits / found["condition"]


def from_fold_dir(folds_dir: Path, families: list[str], val: dict[str, np.ndarray], threads: int = 2
                  ) -> dict[str, FoldValidation]:
    """The held-out validation outputs of the trained folds `folds_dir`/F/best.pt, one per
    training family F (a missing fold is an error: the factors would not be the recipe's)."""
    missing = [f for f in families if not (folds_dir / f / "best.pt").is_file()]
    if missing:
        raise FileNotFoundError(f"{folds_dir} lacks the trained folds {missing} (evaluate --lofo {folds_dir} "
                                "trains them)")
    return {f: fold_validation(load_predictor(folds_dir / f / "best.pt", threads), val, f) for f in families}
