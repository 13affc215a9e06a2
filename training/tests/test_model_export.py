"""RS-Net shapes, trunk loading, ONNX export and the contract fixtures."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest
import torch

from terraspec_train import contract
from terraspec_train.export import ATOL, max_abs_diff, to_onnx
from terraspec_train.fixtures import FIXTURE_FILES, write_fixtures
from terraspec_train.model import build_model, load_densenet_trunk


def test_cell_outputs_and_range():
    m = build_model("cell", 61, 8).eval()
    with torch.no_grad():
        s, c, f = m(torch.rand(3, 3, 48, 48))
    assert s.shape == (3, 61) and c.shape == (3, 8) and f.shape == (3, 2)
    assert float(s.min()) >= 0 and float(s.max()) <= 1


def test_paper_preset_matches_authors_code():
    m = build_model("paper", 1550, 6).eval()
    assert m.fc1.in_features == 5184 and m.fc1.out_features == 1550 and m.fc2.out_features == 1550
    assert m.conv1.in_channels == 160 and m.conv1.padding == (0, 0)
    with torch.no_grad():
        s, _, _ = m(torch.rand(1, 3, 224, 224))
    assert s.shape == (1, 1550) and float(s.min()) >= 0


def test_trunk_loads_torchvision_names_and_freezes(tmp_path):
    src = build_model("cell", 61, 8)
    state = {k: v.clone() for k, v in src.trunk.state_dict().items()}
    state["classifier.weight"] = torch.zeros(1000, 1664)  # torchvision's head, ignored
    torch.save(state, tmp_path / "densenet169.pth")
    dst = build_model("cell", 61, 8)
    n = load_densenet_trunk(dst, tmp_path / "densenet169.pth", freeze=True)
    assert n == len(src.trunk.state_dict())
    w = "features.denseblock2.denselayer12.conv2.weight"
    assert torch.equal(dst.trunk.state_dict()[w], src.trunk.state_dict()[w])
    assert not any(p.requires_grad for p in dst.trunk.parameters())
    del state[w]
    torch.save(state, tmp_path / "broken.pth")
    with pytest.raises(KeyError):
        load_densenet_trunk(build_model("cell", 61, 8), tmp_path / "broken.pth", freeze=False)


def test_onnx_matches_pytorch():
    m = build_model("cell", 61, 8).eval()
    rgb = np.random.default_rng(1).integers(0, 256, (5, 48, 48, 3), dtype=np.uint8)
    assert max_abs_diff(m, to_onnx(m).SerializeToString(), rgb) < ATOL


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    out = tmp_path_factory.mktemp("fixtures")
    write_fixtures(out)
    return out


def test_fixture_files(fixtures):
    assert sorted(p.name for p in fixtures.iterdir()) == sorted(FIXTURE_FILES)


def test_valid_fixture_follows_contract(fixtures):
    info = contract.validate_file(fixtures / "valid.onnx")
    assert len(info.wavelengths_nm) == 61 and info.input_hw == (48, 48) and info.preset == "cell"
    assert len(info.classes) == 8 and np.asarray(info.class_prototypes).shape == (8, 61)
    sess = ort.InferenceSession(str(fixtures / "valid.onnx"))
    out = sess.run(None, {"rgb": np.zeros((3, 48, 48, 3), np.uint8)})
    assert [o.shape for o in out] == [(3, 61), (3, 8), (3, 2)]
    assert [o.name for o in sess.get_outputs()] == list(contract.OUTPUT_NAMES)


@pytest.mark.parametrize("name,needle", [
    ("wrong-input-name.onnx", "inputs are ['image']"),
    ("wrong-input-dtype.onnx", "must be uint8"),
    ("missing-metadata.onnx", "terraspec.classes"),
    ("bad-metadata.onnx", "class_prototypes must be 8x60"),
    ("wrong-output-shape.onnx", "output spectrum dims"),
    ("missing-output.onnx", "expected ['class_logits', 'friction', 'spectrum']"),
    ("truncated.onnx", "not a readable ONNX model"),
])
def test_broken_fixture_fails_for_its_reason(fixtures, name, needle):
    with pytest.raises(contract.ContractError) as e:
        contract.validate_file(fixtures / name)
    assert needle in str(e.value)
