"""How well can any spectrum-only classifier do on this data? The paper's 4-layer
classifier trained and tested on the *true* patch spectra: the upper bound of a
classifier that reads the predicted spectrum alone (the paper's design), whatever the
spectral head reaches."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from terraspec_train.data.generate import load_split
from terraspec_train.data.manifest import read_manifest
from terraspec_train.metrics import confusion, macro_f1
from terraspec_train.model import paper_classifier


def spectral_ceiling(root: Path, epochs: int = 40, seed: int = 0) -> dict[str, float]:
    """Train on true train spectra, keep the epoch best on val, report test accuracy and F1."""
    torch.manual_seed(seed)
    n_classes = len(read_manifest(root)["classes"])
    splits = {s: load_split(root, s) for s in ("train", "val", "test")}
    x = {s: torch.from_numpy(d["spectrum"]).float() for s, d in splits.items()}
    y = {s: torch.from_numpy(d["label"].astype(np.int64)) for s, d in splits.items()}
    mu, sd = x["train"].mean(0), x["train"].std(0) + 1e-6
    x = {s: (v - mu) / sd for s, v in x.items()}
    net = paper_classifier(x["train"].shape[1], n_classes)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-4)
    best_val, best_pred = -1.0, None
    for _ in range(epochs):
        net.train()
        for idx in torch.randperm(len(y["train"])).split(256):
            loss = F.cross_entropy(net(x["train"][idx]), y["train"][idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        net.eval()
        with torch.no_grad():
            val = (net(x["val"]).argmax(1) == y["val"]).float().mean().item()
            if val > best_val:
                best_val, best_pred = val, net(x["test"]).argmax(1).numpy()
    truth = y["test"].numpy()
    assert best_pred is not None, "epochs must be at least 1"
    cm = confusion(truth, best_pred, n_classes)
    return {"val_accuracy": best_val, "test_accuracy": float((best_pred == truth).mean()),
            "test_macro_f1": macro_f1(cm)}
