"""Leave-one-family-out: for each training family F, train without F and score on F.

This is the project's stand-in for an unknown real camera. Each fold is a *short*
training of the `cell` recipe from scratch (FOLD_MINUTES of wall clock, at most
FOLD_EPOCHS epochs, one thread by default), so its absolute figures are those of a
briefly trained model; the fold also reports its score on the families it did see,
so the gap between seen and unseen families is read at equal training.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from terraspec_train.data.families import family_index
from terraspec_train.data.generate import select
from terraspec_train.data.manifest import read_manifest
from terraspec_train.predict import Outputs, load_predictor, predict_all
from terraspec_train.train import FitConfig, fit

FOLD_MINUTES = 4.0
FOLD_EPOCHS = 3
DONE = "done.json"


def train_fold(data: Path, out: Path, family: str, minutes: float, epochs: int, threads: int,
               seed: int = 0) -> Path:
    """Train the fold without `family` unless out/done.json says it is finished; returns best.pt."""
    if not (out / DONE).exists():
        torch.manual_seed(seed)
        state = fit(FitConfig(data=str(data), out=str(out), epochs=epochs, batch_size=64, lr=1e-3, seed=seed,
                              max_minutes=minutes, threads=threads, device="cpu", exclude_family=family))
        (out / DONE).write_text(json.dumps({"excluded_family": family, "minutes": minutes, "epochs": epochs,
                                            "state": state}, indent=1) + "\n")
    return out / "best.pt"


def run_lofo(data: Path, test: dict[str, np.ndarray], out: Path,
             score: Callable[[Outputs, dict[str, np.ndarray]], dict], minutes: float = FOLD_MINUTES,
             epochs: int = FOLD_EPOCHS, threads: int = 1) -> dict:
    """Train every fold on `data` and score it on `test` (the test patches to count,
    e.g. the held-out classes); `score(pred_outputs, arrays)` makes a report dict.

    Returns {"folds": {F: {"held_out": report on F's test patches, "seen": report on the
    other families' test patches, "training": the fold's training record}}, "minutes",
    "epochs"}.
    """
    man = read_manifest(data)
    folds = {}
    for fam in man["training_families"]:
        best = train_fold(data, out / fam, fam, minutes, epochs, threads)
        pred = load_predictor(best, threads)
        is_f = test["family"] == family_index(fam)
        held, seen = select(test, is_f), select(test, ~is_f)
        folds[fam] = {"held_out": score(predict_all(pred, held["rgb"], desc=f"lofo {fam}"), held),
                      "seen": score(predict_all(pred, seen["rgb"], desc=f"lofo {fam} seen"), seen),
                      "training": json.loads((out / fam / DONE).read_text())}
    return {"folds": folds, "minutes": minutes, "epochs": epochs}


def fold_mean(lofo: dict, key: str, part: str = "held_out") -> float:
    """Mean of one figure over the folds (NaN where a fold lacks it)."""
    vals = [f[part].get(key) for f in lofo["folds"].values()]
    vals = [np.nan if v is None else float(v) for v in vals]
    return float(np.mean(vals)) if vals else float("nan")
