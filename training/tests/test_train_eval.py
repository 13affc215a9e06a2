"""fit (resume, budget, DDP), evaluate (checkpoint and ONNX, with regeneration), export."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from terraspec_train import contract
from terraspec_train.data.generate import load_split
from terraspec_train.ceiling import spectral_ceiling
from terraspec_train.evaluate import MeanRGBBaseline, evaluate
from terraspec_train.export import export_checkpoint
from terraspec_train.model import build_model
from terraspec_train.train import FitConfig, fit, joint_loss, to_input, warm_start


def _history(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]


def test_joint_loss_decreases_on_a_fixed_batch(tiny_data):
    torch.manual_seed(0)
    torch.set_num_threads(1)
    d = load_split(tiny_data, "train")
    x = to_input(torch.from_numpy(d["rgb"][:16]))
    y = (torch.from_numpy(d["spectrum"][:16]), torch.from_numpy(d["label"][:16].astype(np.int64)),
         torch.from_numpy(d["friction"][:16]))
    m = build_model("cell", 61, 8)
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    losses = []
    for _ in range(25):
        loss, _ = joint_loss(m(x), *y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def test_fit_writes_checkpoints_and_resumes(tiny_data, tiny_run):
    assert (tiny_run / "last.pt").exists() and (tiny_run / "best.pt").exists()
    assert len(_history(tiny_run)) == 1
    state = fit(FitConfig(data=str(tiny_data), out=str(tiny_run), epochs=2, batch_size=16, threads=1))
    assert state["epoch"] == 2 and state["samples"] == 2 * 48
    assert [h["epoch"] for h in _history(tiny_run)] == [1, 2]


def test_fit_warm_starts_matching_tensors_and_keeps_reshaped_ones_fresh(tiny_run, tmp_path):
    ours = build_model("cell", 61, 8)
    before = {k: v.clone() for k, v in ours.state_dict().items()}
    ck = torch.load(tiny_run / "best.pt", weights_only=False)
    # A checkpoint of the spectrum-only classifier: its first layer has another shape.
    ck["model"]["classifier.0.weight"] = torch.zeros(256, 61)
    torch.save(ck, tmp_path / "spectrum-only.pt")
    loaded, fresh = warm_start(ours, tmp_path / "spectrum-only.pt")
    assert fresh == ["classifier.0.weight"] and loaded == len(before) - 1
    assert torch.equal(ours.state_dict()["classifier.0.weight"], before["classifier.0.weight"])
    w = "trunk.features.denseblock2.denselayer12.conv2.weight"
    assert torch.equal(ours.state_dict()[w], ck["model"][w]) and not torch.equal(before[w], ck["model"][w])


def test_fit_stops_at_time_budget(tiny_data, tmp_path):
    state = fit(FitConfig(data=str(tiny_data), out=str(tmp_path), epochs=50, batch_size=8,
                          threads=1, max_minutes=0.001))
    assert state["epoch"] < 50 and (tmp_path / "last.pt").exists()


def test_ddp_world_size_two(tiny_data, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "terraspec_train.cli", "fit", "--data", str(tiny_data), "--out", str(tmp_path),
           "--epochs", "1", "--batch-size", "8", "--threads", "1", "--device", "cpu", "--limit-train", "32"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    h = _history(tmp_path)
    assert len(h) == 1 and h[0]["epoch"] == 1
    ck = torch.load(tmp_path / "last.pt", weights_only=False)
    assert ck["state"]["samples"] == 32  # both ranks' halves


def test_baseline_is_nearest_mean_rgb(tiny_data):
    tr = load_split(tiny_data, "train")
    base = MeanRGBBaseline(tr, 8)
    spec, cls, fr = base(base.rgb.reshape(8, 1, 1, 3).repeat(4, 1).repeat(4, 2))
    assert cls.tolist() == list(range(8))
    np.testing.assert_allclose(spec[3], tr["spectrum"][tr["label"] == 3].mean(0))
    assert fr.shape == (8, 2)


def test_evaluate_checkpoint_then_onnx_reproduces(tiny_data, tiny_run, tmp_path):
    ck_eval = evaluate(tiny_run / "last.pt", tiny_data, tmp_path / "ck", threads=1)
    for f in ("metrics.json", "report.md", "confusion.png", "confusion-baseline.png", "spectra.png",
              "unseen-spectra.png", "band-rmse.png"):
        assert (tmp_path / "ck" / f).stat().st_size > 0
    h = ck_eval["headline"]
    assert 0 <= h["macro_f1"] <= 1 and h["spectral_mse"] > 0
    assert set(ck_eval["model_report"]["unseen"]) == {"char", "paint", "metal"}
    onnx_path = tmp_path / "m.onnx"
    export_checkpoint(tiny_run / "last.pt", tiny_data, tmp_path / "ck" / "metrics.json", onnx_path)
    info = contract.validate_file(onnx_path)
    assert info.metrics == h and info.dataset["seed"] == 3
    # Without the data directory, evaluate regenerates it from the model's metadata.
    copy = tmp_path / "regenerated"
    onnx_eval = evaluate(onnx_path, copy, tmp_path / "onnx", threads=1)
    assert onnx_eval["dataset_hash"] == ck_eval["dataset_hash"]
    for k, v in h.items():
        assert abs(onnx_eval["headline"][k] - v) < 1e-4, k
    shutil.rmtree(copy)


def test_fit_rejects_preset_that_does_not_match_the_data(tiny_data, tmp_path):
    with pytest.raises(ValueError, match="preset paper takes"):
        fit(FitConfig(data=str(tiny_data), out=str(tmp_path), preset="paper", epochs=1, threads=1))


def test_classifier_ceiling_reports_accuracy_and_f1_within_range(tiny_data):
    r = spectral_ceiling(tiny_data, epochs=3)
    assert set(r) == {"val_accuracy", "test_accuracy", "test_macro_f1"}
    assert all(0.0 <= v <= 1.0 for v in r.values())
    # Above chance (1/8) even on the tiny split: the true spectra carry class information.
    assert r["test_accuracy"] > 0.2
