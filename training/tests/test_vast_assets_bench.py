"""load-vast on a tiny tree in VAST's layout, make-assets, bench, and the CLI."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

from terraspec_train import cli, vast
from terraspec_train.assets import TILE_PX, make_assets
from terraspec_train.bench import bench
from terraspec_train.data.generate import load_split
from terraspec_train.data.spectra import TRAINED_CLASSES

N_RAW = 2 * 2000  # interleaved (wavelength, count) pairs for 2000 bins


def _write_vast(root):
    (root / "data").mkdir(parents=True)
    (root / "calibration").mkdir()
    dark = np.zeros((1, N_RAW))
    dark[0, 0::2] = np.linspace(340.0, 1110.0, 2000)  # wavelength columns
    dark[0, 1::2] = 1000.0
    light = dark.copy()
    light[0, 1::2] = 5000.0
    light[0, 1::2][:300] = 1500.0  # below the 2000 floor in the first bins
    np.save(root / "calibration" / "dark_min.npy", dark)
    np.save(root / "calibration" / "light_max.npy", light)
    rows = ["index,class"]
    samples = [("grass", 3000.0)] * 3 + [("sand", 3400.0)] * 3 + [("concrete", 2600.0), ("sand", 500.0)]
    for i, (cls, level) in enumerate(samples, start=1):
        spec = np.repeat(dark, 3, axis=0)
        spec[:, 1::2] = [[level], [level + 400.0], [100.0]]  # third reading is dark -> dropped
        np.save(root / "data" / f"{i:07d}_spec.npy", spec)
        Image.new("RGB", (1700, 900), (120, 90, 60)).save(root / "data" / f"{i:07d}_img.jpg")
        rows.append(f"{i:07d},{cls}")
    (root / "labels.csv").write_text("\n".join(rows) + "\n")


def test_load_vast_calibration_splits_and_tiling(tmp_path):
    _write_vast(tmp_path / "vast")
    m = vast.load_vast(tmp_path / "vast", tmp_path / "vast" / "labels.csv", tmp_path / "out", 32,
                       ["grass", "sand"])
    assert m["samples"] == 7 and m["skipped_samples"] == 1  # the last sand sample is all dark
    assert m["unseen_classes"] == [c for c in vast.VAST_CLASSES if c not in ("grass", "sand")]
    assert len(m["wavelengths_nm"]) == 1550 and 340 < m["wavelengths_nm"][0] < m["wavelengths_nm"][-1] < 1110
    assert sum(m["sizes"][s] for s in ("train", "val", "test")) == 2 * 6  # 1700 x 900 -> two 816 tiles
    un = load_split(tmp_path / "out", "unseen")
    assert un["rgb"].shape == (2, 32, 32, 3) and (un["label"] == m["unseen_classes"].index("concrete")).all()
    # concrete: mean of 2600 and 3000 = 2800 -> (2800 - 1000) / (5000 - 1000); floor 2000 below bin 300.
    np.testing.assert_allclose(un["spectrum"][0, 100], 0.45, atol=1e-5)
    np.testing.assert_allclose(un["spectrum"][0, 10], 1.0, atol=1e-5)
    np.testing.assert_allclose(un["friction"], vast.VAST_FRICTION["concrete"])
    tr = load_split(tmp_path / "out", "train")
    assert tr["spectrum"].shape[1] == 1550 and tr["spectrum"].max() <= 1.0


def test_make_assets_tiles(tmp_path):
    m = make_assets(tmp_path, seed=0)
    assert m["tile_px"] == TILE_PX == 192 and m["cell_size_m"] == 0.25 and m["tile_size_m"] == 1.0
    assert m["classes"] == list(TRAINED_CLASSES) and len(m["tiles"]) == 3 * len(TRAINED_CLASSES)
    assert json.loads((tmp_path / "manifest.json").read_text()) == m
    by = {(t["class"], t["condition"]): t for t in m["tiles"]}
    for cls in TRAINED_CLASSES:
        dry, wet, icy = (by[(cls, c)] for c in ("dry", "wet", "icy"))
        img = {c: np.asarray(Image.open(tmp_path / by[(cls, c)]["file"])) for c in ("dry", "wet")}
        assert img["dry"].shape == (192, 192, 3) and img["dry"].dtype == np.uint8
        assert np.all(np.asarray(wet["spectrum"]) < np.asarray(dry["spectrum"]))
        assert icy["friction"] < wet["friction"] <= dry["friction"]
        # Same ground: the wet tile's brightness pattern follows the dry tile's.
        g = {c: v.mean(-1).ravel() for c, v in img.items()}
        assert np.corrcoef(g["dry"], g["wet"])[0, 1] > 0.6


def test_bench_reports_positive_rates(tmp_path):
    rows = bench([48], [1, 2], [1], 0.05, tmp_path / "b.json")
    assert len(rows) == 2 and all(r["torch_img_s"] > 0 and r["ort_img_s"] > 0 for r in rows)
    assert json.loads((tmp_path / "b.json").read_text()) == rows


def test_cli_make_dataset_and_fixtures(tmp_path):
    assert cli.main(["make-dataset", "--output", str(tmp_path / "d"), "--train", "8", "--val", "8",
                     "--test", "8", "--unseen", "3"]) == 0
    assert len(load_split(tmp_path / "d", "train")["label"]) == 8
    assert cli.main(["make-contract-fixtures", str(tmp_path / "fx")]) == 0
    assert (tmp_path / "fx" / "valid.onnx").exists() and (tmp_path / "fx" / "truncated.onnx").exists()
