"""fit (resume, budget, DDP), evaluate (checkpoint and ONNX, with regeneration), export."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from terraspec_train import contract
from terraspec_train.baselines import FrictionLookup, QuadraticRGBRegression
from terraspec_train.ceiling import spectral_ceiling
from terraspec_train.context import CONTEXT_FIELDS, context_arrays
from terraspec_train.data.generate import load_split, select
from terraspec_train.data.spectra import TRAINED_CLASSES as CLASSES
from terraspec_train.evaluate import BASELINE_FIGURES, BASELINE_KEYS, FLAT, MeanRGBBaseline, evaluate
from terraspec_train.export import export_checkpoint
from terraspec_train.model import build_model
from terraspec_train.predict import load_predictor
from terraspec_train.train import FitConfig, fit, joint_loss, to_input, warm_start


def _history(out: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]


def test_joint_loss_decreases_on_a_fixed_batch(tiny_data):
    torch.manual_seed(0)
    torch.set_num_threads(1)
    d = load_split(tiny_data, "train")
    x = to_input(torch.from_numpy(d["rgb"][:16]))
    y = (torch.from_numpy(d["spectrum"][:16]), torch.from_numpy(d["label"][:16].astype(np.int64)),
         torch.from_numpy(d["friction"][:16]), torch.from_numpy(d["condition"][:16].astype(np.int64)))
    m = build_model("cell", 61, 8, list(CLASSES), ["dry", "wet", "icy"])
    ctx = torch.from_numpy(context_arrays(select(d, np.arange(len(d["label"])) < 16), 0.002))
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    losses = []
    for _ in range(25):
        loss, _ = joint_loss(m.forward_all(x, ctx), *y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def test_fit_writes_checkpoints_and_resumes(tiny_data, tiny_run):
    assert (tiny_run / "last.pt").exists() and (tiny_run / "best.pt").exists()
    assert len(_history(tiny_run)) == 1
    state = fit(FitConfig(data=str(tiny_data), out=str(tiny_run), epochs=2, batch_size=16, threads=1))
    assert state["epoch"] == 2 and state["samples"] == 2 * 72
    assert [h["epoch"] for h in _history(tiny_run)] == [1, 2]
    from terraspec_train.train import resolve_precision

    expected = resolve_precision("auto", torch.device("cpu"))
    assert [h["precision"] for h in _history(tiny_run)] == [expected] * 2, "auto resolved and recorded"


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
           "--epochs", "1", "--batch-size", "8", "--threads", "1", "--device", "cpu", "--limit-train", "32",
           "--no-compile"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240, check=False)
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
              "unseen-spectra.png", "band-rmse.png", "reliability.png"):
        assert (tmp_path / "ck" / f).stat().st_size > 0
    h = ck_eval["headline"]
    baselines = {f"{prefix}_{name}_{k}" for prefix in ("test", "demo_family") for name in BASELINE_KEYS
                 for k in BASELINE_FIGURES}
    assert set(h) == ({f"test_{k}" for k in FLAT} | {f"test_no_metadata_{k}" for k in FLAT}
                      | {f"demo_family_{k}" for k in ("accuracy", *FLAT)} | baselines)
    assert 0 <= h["test_class_ece"] <= 1 and h["test_class_nll"] > 0 and 0 <= h["test_oracle_macro_f1"] <= 1
    assert 0 <= h["test_macro_f1"] <= 1 and h["test_spectral_mse"] > 0
    assert 0 <= h["test_condition_accuracy"] <= 1 and 0 <= h["test_no_metadata_condition_accuracy"] <= 1
    rep = ck_eval["model_report"]
    assert set(rep["per_condition"]["wet"]) >= {"condition_accuracy", "accuracy", "spectral_mse", "friction_mae"}
    assert set(rep["condition_accuracy_per_class"]) <= set(CLASSES)
    assert set(rep["brightness"]["probe_r2"]) == {"exposure", "white_balance", "exposure_and_white_balance"}
    assert rep["spectral_mse_best_gain"] <= rep["spectral_mse"] + 1e-9
    assert set(ck_eval["model_report"]["unseen"]) == {"char", "paint", "metal"}
    onnx_path = tmp_path / "m.onnx"
    export_checkpoint(tiny_run / "last.pt", tiny_data, tmp_path / "ck" / "metrics.json", onnx_path)
    info = contract.validate_file(onnx_path)
    assert info.metrics == h and info.dataset["seed"] == 3 and info.version == "3"
    assert info.embedding["width"] == 64 and info.calibration["class_temperature"] > 0
    assert info.context_reference_exposure > 0 and len(info.residual_covariance) == 61
    # Without the data directory, evaluate regenerates it from the model's metadata.
    copy = tmp_path / "regenerated"
    onnx_eval = evaluate(onnx_path, copy, tmp_path / "onnx", threads=1)
    assert onnx_eval["dataset_hash"] == ck_eval["dataset_hash"]
    # The export calibrates the friction variance and the logits' temperatures on the
    # validation split: coverage, width and the model's probability scores may move;
    # everything else (accuracy, F1, the baselines) must reproduce.
    calibrated = ("friction_coverage", "interval_width", "_ece", "_nll", "_brier")
    for k, v in h.items():
        model_figure = "boosting" not in k and "oracle" not in k
        if v is not None and not (model_figure and any(c in k for c in calibrated)):
            assert abs(onnx_eval["headline"][k] - v) < 1e-4, k
    assert onnx_eval["model_report"]["novelty"]["auroc_unseen_vs_test"] >= 0
    shutil.rmtree(copy)


def test_evaluate_reports_conditions_baselines_families_and_lofo(tiny_data, tiny_run, tmp_path):
    r = evaluate(tiny_run / "last.pt", tiny_data, tmp_path / "ev", threads=1, lofo_dir=tmp_path / "lofo",
                 lofo_minutes=0.05, lofo_epochs=1)
    rep = r["model_report"]
    assert set(rep["per_condition"]) == {"dry", "wet", "icy"}
    assert all("friction_mae" in v and "spectral_mse" in v for v in rep["per_condition"].values())
    assert set(rep["baselines"]) == {"nearest_class", "quadratic_rgb", "lookup_true_class", "lookup_predicted_class",
                                     "lookup_predicted_class_condition", "hand_features_boosting",
                                     "oracle_true_spectrum"}
    assert set(rep["demo_baselines"]) == {"hand_features_boosting", "oracle_true_spectrum"}
    assert rep["friction_interval_width_median"] > 0
    assert set(rep["families"]) == {"dslr", "cie", "smooth"} and rep["demo"]["n"] == 18
    # sand and tile have one surface: not in the headline, reported apart.
    assert r["held_out"]["sand"] is False and rep["not_held_out"]["n"] > 0
    assert rep["n"] + rep["not_held_out"]["n"] == 72
    folds = r["lofo"]["folds"]
    assert set(folds) == {"dslr", "cie", "smooth"}
    for fam, f in folds.items():
        # 24 test patches per family, of which sand and tile (not held out) are left out.
        assert f["training"]["excluded_family"] == fam and f["held_out"]["n"] == 18
    assert {f"lofo_{k}" for k in FLAT} <= set(r["headline"])
    mean = np.mean([f["held_out"]["spectral_mse"] for f in folds.values()])
    assert abs(r["headline"]["lofo_spectral_mse"] - mean) < 1e-5
    assert set(folds["cie"]["classifier_comparison"]) == {"spectrum_only", "spectrum_texture"}
    assert folds["cie"]["held_out_no_metadata"]["n"] == 18
    # Each fold's baselines are fitted without its family and scored on its held-out patches.
    assert folds["cie"]["baselines"]["oracle_true_spectrum"]["n"] == 18
    assert all(isinstance(f["training"]["temperatures"]["class"], float) for f in folds.values())
    # Each fold is scored with the transfer factors of the other folds (nested).
    decision = r["lofo"]["transfer"]
    assert json.loads((tmp_path / "lofo" / "transfer.json").read_text()) == decision
    for fam, f in folds.items():
        assert f["transfer_fitted"]["folds"] == sorted(set(folds) - {fam}) and f["transfer_fitted"]["class"] > 0
        for head in ("class", "condition"):
            kept = decision[head]["kept"]
            assert f["transfer"][head] == (f["transfer_fitted"][head] if kept else 1.0)
        before = f["held_out_validation_temperature_only"]["class"]
        assert before["accuracy"] == f["held_out"]["accuracy"] and before["n"] == 18
        applied = f["held_out_with_both_factors" if decision["class"]["kept"] else
                    "held_out_validation_temperature_only"]["class"]
        assert abs(applied["nll"] - f["held_out"]["class_nll"]) < 1e-9
    for head in ("class", "condition"):
        mean = np.mean([f["held_out_with_both_factors"][head]["nll"] - f["held_out_validation_temperature_only"][head]
                        ["nll"] for f in folds.values()])
        assert abs(decision[head]["nll_change"] - mean) < 1e-9
    # export bakes the factors of every fold into the temperatures; the logits are the
    # export without them, divided by the factors.
    plain, moved = tmp_path / "plain.onnx", tmp_path / "transfer.onnx"
    export_checkpoint(tiny_run / "last.pt", tiny_data, None, plain, threads=1)
    export_checkpoint(tiny_run / "last.pt", tiny_data, None, moved, threads=1, transfer_folds=tmp_path / "lofo")
    cal_plain, cal = contract.validate_file(plain).calibration, contract.validate_file(moved).calibration
    assert cal["transfer"]["families"] == ["cie", "dslr", "smooth"]
    for head in ("class", "condition"):
        factor = cal["transfer"][f"{head}_factor"]
        assert cal["validation_temperatures"][head] == cal_plain[f"{head}_temperature"]
        assert abs(cal[f"{head}_temperature"] - cal_plain[f"{head}_temperature"] * factor) < 1e-5
    rgb = np.asarray(load_split(tiny_data, "test")["rgb"][:8])
    a, b = load_predictor(plain, 1), load_predictor(moved, 1)
    ctx = np.zeros((8, len(CONTEXT_FIELDS)), np.float32)
    out_plain, out_moved = a.run(rgb, ctx), b.run(rgb, ctx)
    assert np.allclose(out_moved[1] * cal["transfer"]["class_factor"], out_plain[1], atol=1e-4)
    assert np.allclose(out_moved[3] * cal["transfer"]["condition_factor"], out_plain[3], atol=1e-4)
    assert cal["transfer"]["kept"] == {h: decision[h]["kept"] for h in ("class", "condition")}
    (tmp_path / "none").mkdir()
    with pytest.raises(FileNotFoundError, match="transfer.json is missing"):
        export_checkpoint(tiny_run / "last.pt", tiny_data, None, moved, threads=1, transfer_folds=tmp_path / "none")
    shutil.copy(tmp_path / "lofo" / "transfer.json", tmp_path / "none")
    with pytest.raises(FileNotFoundError, match="lacks the trained folds"):
        export_checkpoint(tiny_run / "last.pt", tiny_data, None, moved, threads=1, transfer_folds=tmp_path / "none")
    assert {"lofo_class_ece", "lofo_boosting_macro_f1", "lofo_oracle_macro_f1"} <= set(r["headline"])
    text = (tmp_path / "ev" / "report.md").read_text()
    assert "Leave-one-family-out" in text and "quadratic mean-RGB" in text and "not held out" in text.lower()
    assert "Headline: the model against what the data allow" in text and "Not measurable" in text
    # Folds are reused, not retrained, on the next call.
    before = (tmp_path / "lofo" / "dslr" / "best.pt").stat().st_mtime_ns
    evaluate(tiny_run / "last.pt", tiny_data, tmp_path / "ev2", threads=1, lofo_dir=tmp_path / "lofo")
    assert (tmp_path / "lofo" / "dslr" / "best.pt").stat().st_mtime_ns == before


def test_fit_leaves_out_a_family(tiny_data, tmp_path):
    state = fit(FitConfig(data=str(tiny_data), out=str(tmp_path), epochs=1, batch_size=16, threads=1,
                          exclude_family="cie"))
    assert state["samples"] == 54  # 72 train patches of four families (three and the randomised one), 18 each
    both = fit(FitConfig(data=str(tiny_data), out=str(tmp_path / "both"), epochs=1, batch_size=16, threads=1,
                         exclude_family="cie,random"))
    assert both["samples"] == 36


def test_quadratic_baseline_and_friction_lookup():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (40, 1, 1, 3)).astype(np.uint8)
    x = rgb.reshape(40, 3) / 255.0
    spec = np.stack([0.1 + 0.3 * x[:, 0] ** 2, 0.2 * x[:, 1] * x[:, 2] + 0.1], 1)
    q = QuadraticRGBRegression({"rgb": rgb, "spectrum": spec})
    np.testing.assert_allclose(q(rgb), spec, atol=2e-3)
    train = {"label": np.array([0, 0, 1, 1]), "condition": np.array([0, 1, 0, 0]),
             "friction": np.array([0.8, 0.5, 0.6, 0.4])}
    look = FrictionLookup(train, 2, 2)
    np.testing.assert_allclose(look(np.array([0, 0, 1]), np.array([0, 1, 0])), [0.8, 0.5, 0.5])
    assert np.isnan(look.table[1, 1])


def test_fit_rejects_preset_that_does_not_match_the_data(tiny_data, tmp_path):
    with pytest.raises(ValueError, match="preset paper takes"):
        fit(FitConfig(data=str(tiny_data), out=str(tmp_path), preset="paper", epochs=1, threads=1))


def test_classifier_ceiling_reports_accuracy_and_f1_within_range(tiny_data):
    r = spectral_ceiling(tiny_data, epochs=3)
    assert set(r) == {"val_accuracy", "test_accuracy", "test_macro_f1"}
    assert all(0.0 <= v <= 1.0 for v in r.values())
    # Above chance (1/8) even on the tiny split: the true spectra carry class information.
    assert r["test_accuracy"] > 0.2


def test_frozen_trunk_lofo_trains_heads_only(tiny_data, tiny_run, tmp_path):
    r = evaluate(tiny_run / "last.pt", tiny_data, tmp_path / "ev", threads=1, lofo_dir=tmp_path / "lofo",
                 lofo_epochs=2, lofo_recipe="frozen", lofo_init_from=str(tiny_run / "last.pt"))
    assert r["lofo"]["recipe"] == "frozen" and set(r["lofo"]["folds"]) == {"dslr", "cie", "smooth"}
    init = torch.load(tiny_run / "last.pt", weights_only=False)["model"]
    fold = torch.load(tmp_path / "lofo" / "cie" / "best.pt", weights_only=False)["model"]
    w = "trunk.features.denseblock2.denselayer12.conv2.weight"
    assert torch.equal(fold[w], init[w]) and not torch.equal(fold["fc2.weight"], init["fc2.weight"])
    assert (tmp_path / "lofo" / "features-train.npy").exists()
    assert "frozen-trunk recipe" in (tmp_path / "ev" / "report.md").read_text()


def test_fit_freeze_stem_trains_block2_and_heads_only(tiny_data, tiny_run, tmp_path):
    state = fit(FitConfig(data=str(tiny_data), out=str(tmp_path), epochs=1, batch_size=16, threads=1,
                          precision="bf16", freeze_stem=True, init_from=str(tiny_run / "last.pt")))
    assert state["epoch"] == 1
    init = torch.load(tiny_run / "last.pt", weights_only=False)["model"]
    got = torch.load(tmp_path / "last.pt", weights_only=False)["model"]
    for k in ("trunk.features.conv0.weight", "trunk.features.denseblock1.denselayer6.norm2.running_mean",
              "trunk.features.transition1.conv.weight"):
        assert torch.equal(init[k], got[k]), k
    assert not torch.equal(init["trunk.features.denseblock2.denselayer1.conv1.weight"],
                           got["trunk.features.denseblock2.denselayer1.conv1.weight"])
    assert not torch.equal(init["condition.0.weight"], got["condition.0.weight"])


def test_compiled_forward_matches_eager_and_leaves_the_module(tiny_data):
    from terraspec_train.train import forward_passes

    torch.manual_seed(0)
    model = build_model("cell", 61, 8, list(CLASSES), ["dry", "wet", "icy"]).eval()
    t1 = model.trunk.stem(to_input(torch.from_numpy(load_split(tiny_data, "val")["rgb"][:4])))
    ctx = torch.zeros(4, 4)
    (_, eager), (_, compiled) = forward_passes(model, False), forward_passes(model, True)
    with torch.no_grad():
        a, b = eager(t1, ctx), compiled(t1, ctx)
    for k in ("spectrum", "friction", "condition_logits"):
        assert torch.allclose(a[k], b[k], atol=1e-4), k
    # fit checkpoints the module itself, which compiling leaves as it was.
    assert type(model).__name__ == "RSNet" and not any("_orig_mod" in k for k in model.state_dict())


def test_auto_precision_is_bf16_only_where_the_cpu_has_bf16_units():
    import torch

    from terraspec_train.train import resolve_precision

    cpu = torch.device("cpu")
    assert resolve_precision("auto", cpu, ["avx512f"]) == "fp32", "AVX-512 alone emulates bf16"
    assert resolve_precision("auto", cpu, ["avx512f", "avx512_bf16"]) == "bf16"
    assert resolve_precision("auto", cpu, ["amx_bf16", "amx_tile"]) == "bf16"
    assert resolve_precision("fp32", cpu, ["avx512_bf16"]) == "fp32", "a named precision is kept"
    assert resolve_precision("bf16", cpu, []) == "bf16"
