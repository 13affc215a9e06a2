"""load-vast on a tiny tree in VAST's layout, make-assets, bench, and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from terraspec_train import cli, vast
from terraspec_train.assets import TILE_PX, make_assets
from terraspec_train.bench import bench, bench_train
from terraspec_train.data.generate import load_split
from terraspec_train.data.spectra import TRAINED_CLASSES, UNSEEN_CLASSES
from terraspec_train.train import joint_loss

N_BINS = 2048  # StellarNet BlueWave pixels: spectra are 2 x 2048 interleaved columns


def _readings(counts: np.ndarray, wl: np.ndarray) -> np.ndarray:
    """Spectrometer readings [R, 2 * N_BINS]: (wavelength, count) pairs interleaved."""
    out = np.empty((len(counts), 2 * N_BINS))
    out[:, 0::2] = wl
    out[:, 1::2] = counts
    return out


def _write_vast(root):
    """A tiny VAST tree in the authors' layout; calibration vectors made their way: per
    pixel, the minimum count of dark readings and the maximum of white-reference readings."""
    (root / "data").mkdir(parents=True)
    (root / "calibration").mkdir()
    wl = np.linspace(340.0, 1110.0, N_BINS)
    dark_reads = 1000.0 + np.arange(3)[:, None] * 10.0 + np.zeros(N_BINS)
    white_reads = 5000.0 - np.arange(3)[:, None] * 10.0 + np.zeros(N_BINS)
    white_reads[:, :400] = 1500.0  # weak lamp in the blue: below the 2000 floor
    np.save(root / "calibration" / "dark_min.npy", dark_reads.min(0))
    np.save(root / "calibration" / "light_max.npy", white_reads.max(0))
    rows = ["index,class"]
    # (index, class, count level): runs of consecutive indices are sequences.
    plan = ([(i, "grass", 3000.0) for i in (1, 2, 3, 5, 6, 8, 9)]
            + [(i, "sand", 3400.0) for i in (11, 12, 14, 16, 17)]
            + [(20, "carpet", 2600.0), (21, "carpet", 2600.0), (30, "sand", 500.0)])
    for i, cls, level in plan:
        counts = np.full((3, N_BINS), level)
        counts[1] += 400.0
        counts[2] = 100.0  # a dark reading: dropped
        np.save(root / "data" / f"{i:07d}_spec.npy", _readings(counts, wl))
        Image.new("RGB", (1700, 900), (120, 90, 60)).save(root / "data" / f"{i:07d}_img.jpg")
        rows.append(f"{i:07d},{cls}")
    (root / "labels.csv").write_text("\n".join(rows) + "\n")
    return wl


def test_calibrate_uses_calibration_vectors_as_they_are():
    wl = np.linspace(340.0, 1110.0, N_BINS)
    dark, light = np.full(N_BINS, 1000.0), np.full(N_BINS, 5000.0)
    light[:300] = 1500.0
    counts = np.full((2, N_BINS), 3000.0)
    r = vast.calibrate(_readings(counts, wl), dark, light)
    assert r is not None and r.shape == (1550,)
    np.testing.assert_allclose(r[100], 0.5, atol=1e-6)  # (3000 - 1000) / (5000 - 1000)
    np.testing.assert_allclose(r[10], 1.0)  # bin 260 < 300: light floored to 2000 -> clipped
    # Dark readings are judged on the mean of *all* counts, as the authors do: bright in
    # bins 250..1800 but dark elsewhere gives a mean <= 1800 and is dropped.
    half = np.zeros((1, N_BINS))
    half[0, 250:1800] = 2300.0  # band mean 2300, overall mean 1741
    assert vast.calibrate(_readings(half, wl), dark, light) is None
    # An interleaved calibration file is not the authors' layout: a clear error.
    with pytest.raises(ValueError, match="plain count vectors"):
        vast.calibrate(_readings(counts, wl), _readings(dark[None], wl), light)


def test_load_vast_authors_layout_sequences_and_friction(tmp_path):
    wl = _write_vast(tmp_path / "vast")
    m = vast.load_vast(tmp_path / "vast", tmp_path / "vast" / "labels.csv", tmp_path / "out", 32,
                       ["grass", "sand"])
    assert m["samples"] == 14 and m["skipped_samples"] == 1  # index 30 is all dark
    assert m["split"] == "by sequence" and m["sequences"] == 7
    assert m["unseen_classes"] == [c for c in vast.VAST_CLASSES if c not in ("grass", "sand")]
    np.testing.assert_allclose(m["wavelengths_nm"], wl[250:1800])
    parts = {s: load_split(tmp_path / "out", s) for s in ("train", "val", "test")}
    assert sum(len(p["label"]) for p in parts.values()) == 12  # whole image resized: one per sample
    seq_split: dict[int, str] = {}
    for s, p in parts.items():
        for q in p["sequence"].tolist():
            assert seq_split.setdefault(q, s) == s  # a sequence never straddles splits
    un = load_split(tmp_path / "out", "unseen")
    assert un["rgb"].shape == (2, 32, 32, 3)
    # carpet: mean of 2600 and 3000 = 2800 -> (2800 - 1000) / (5000 - 1000) = 0.45.
    np.testing.assert_allclose(un["spectrum"][0, 400], 0.45, atol=1e-5)
    np.testing.assert_allclose(un["spectrum"][0, 10], 1.0, atol=1e-5)
    np.testing.assert_allclose(un["friction"], 0.3)  # the authors' carpet
    fr = np.concatenate([p["friction"][p["label"] == 1] for p in parts.values()])
    assert len(fr) and np.isnan(fr).all()  # sand is a no-go class: no friction target
    tiled = vast.load_vast(tmp_path / "vast", tmp_path / "vast" / "labels.csv", tmp_path / "tiled", 32,
                           ["grass", "sand"], tile=True)
    assert sum(tiled["sizes"][s] for s in ("train", "val", "test")) == 2 * 12  # 1700 x 900 -> two 816 tiles


def _outputs(n: int) -> dict[str, torch.Tensor]:
    logits = torch.randn(n, 2)
    return {"spectrum": torch.rand(n, 5), "class_logits_trunk": logits, "class_logits_spectrum": logits,
            "condition_logits": torch.randn(n, 1), "friction": torch.zeros(n, 2)}


def test_no_go_friction_is_masked_in_the_loss():
    out = _outputs(4)
    spec, lab, cond = torch.rand(4, 5), torch.tensor([0, 1, 0, 1]), torch.zeros(4, dtype=torch.long)
    with_nan = torch.tensor([0.5, float("nan"), 0.7, float("nan")])
    loss, parts = joint_loss(out, spec, lab, with_nan, cond)
    assert torch.isfinite(loss)
    _, only = joint_loss({k: v[[0, 2]] for k, v in out.items()}, spec[[0, 2]], lab[[0, 2]], with_nan[[0, 2]],
                         cond[[0, 2]])
    assert abs(parts["nll"] - only["nll"]) < 1e-6


def test_bench_train_reports_fp32_and_bf16(tmp_path):
    r = bench_train(["fp32", "bf16"], batch=4, steps=1, threads=1, out=tmp_path / "t.json", rounds=1)
    assert [row["variant"] for row in r["rows"]] == ["fp32", "bf16"]
    assert all(row["samples_per_s"] > 0 for row in r["rows"]) and r["cpu"] and r["fastest"] in ("fp32", "bf16")
    assert json.loads((tmp_path / "t.json").read_text())["rows"] == r["rows"]


def test_make_assets_tiles(tmp_path):
    m = make_assets(tmp_path, seed=0, variants=2)
    assert m["version"] == 2 and m["variants"] == 2 and m["family"] == "demo" and m["spectra_split"] == "test"
    assert m["tile_px"] == TILE_PX == 192 and m["cell_size_m"] == 0.25 and m["tile_size_m"] == 1.0
    assert m["classes"] == list(TRAINED_CLASSES) and m["unseen_classes"] == list(UNSEEN_CLASSES)
    assert len(m["tiles"]) == 2 * 3 * (len(TRAINED_CLASSES) + len(UNSEEN_CLASSES))
    assert m["not_held_out"] == ["sand", "tile"]
    assert json.loads((tmp_path / "manifest.json").read_text()) == m
    by = {(t["class"], t["condition"], t["variant"]): t for t in m["tiles"]}
    assert len(by) == len(m["tiles"])
    corr = []
    for cls in [*TRAINED_CLASSES, *UNSEEN_CLASSES]:
        for v in range(2):
            dry, wet, icy = (by[(cls, c, v)] for c in ("dry", "wet", "icy"))
            assert dry["file"] == f"{cls}_dry_{v}.png"
            img = {c: np.asarray(Image.open(tmp_path / by[(cls, c, v)]["file"])) for c in ("dry", "wet")}
            assert img["dry"].shape == (192, 192, 3) and img["dry"].dtype == np.uint8
            assert np.all(np.asarray(wet["spectrum"]) < np.asarray(dry["spectrum"]))
            assert icy["friction"] < wet["friction"] <= dry["friction"]
            assert dry["meta"] == wet["meta"] == icy["meta"] and dry["meta"]["exposure_s"] > 0
            g = {c: x.mean(-1).ravel() for c, x in img.items()}
            corr.append(np.corrcoef(g["dry"], g["wet"])[0, 1])
        # Variants are different ground.
        a, b = (np.asarray(Image.open(tmp_path / by[(cls, "dry", v)]["file"])) for v in (0, 1))
        assert np.abs(a.astype(int) - b).mean() > 2
    # Same ground: a wet tile's brightness pattern follows its dry tile's (puddle glare
    # in the depressions weakens it where the dry tile is flat, e.g. grass in shade).
    assert min(corr) > 0 and np.median(corr) > 0.6


def test_bench_reports_positive_rates(tmp_path):
    rows = bench([48], [1, 2], [1], 0.05, tmp_path / "b.json")
    assert len(rows) == 2 and all(r["torch_img_s"] > 0 and r["ort_img_s"] > 0 for r in rows)
    assert json.loads((tmp_path / "b.json").read_text()) == rows


def test_cli_make_dataset_and_fixtures(tmp_path):
    assert cli.main(["make-dataset", "--output", str(tmp_path / "d"), "--train", "24", "--val", "8",
                     "--test", "8", "--unseen", "3", "--demo", "3"]) == 0
    assert len(load_split(tmp_path / "d", "train")["label"]) == 24
    assert cli.main(["make-contract-fixtures", str(tmp_path / "fx")]) == 0
    assert (tmp_path / "fx" / "valid.onnx").exists() and (tmp_path / "fx" / "truncated.onnx").exists()
    assert (tmp_path / "fx" / "valid-v1.onnx").exists() and (tmp_path / "fx" / "wrong-context-width.onnx").exists()
