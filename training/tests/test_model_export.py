"""RS-Net shapes, trunk loading, ONNX export and the contract fixtures."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import onnxruntime as ort
import pytest
import torch

from terraspec_train import contract
from terraspec_train.export import ATOL, max_abs_diff, to_onnx
from terraspec_train.fixtures import FIXTURE_FILES, write_fixtures
from terraspec_train.model import (FUSED_CHANNELS, PRESETS, TRUNK_STATS, RSNet, build_model, load_densenet_trunk,
                                   model_from_config)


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


def _logits_before_and_after_a_texture_change(model: RSNet) -> tuple[torch.Tensor, torch.Tensor]:
    """Class logits with the spectrum head's output pinned, before and after scaling the
    fused trunk features (a change of texture statistics the spectrum cannot see)."""
    model.eval()
    x = torch.rand(2, 3, 48, 48)
    model.fc2.register_forward_hook(lambda _m, _i, out: torch.zeros_like(out))
    with torch.no_grad():
        before = model(x)[1]
        model.trunk.register_forward_hook(lambda _m, _i, out: out * 1.5)
        after = model(x)[1]
    return before, after


def test_cell_classifier_reads_texture_and_a_spectrum_classifier_does_not():
    cell = build_model("cell", 61, 8)
    assert cell.classifier[0].in_features == 61 + TRUNK_STATS * FUSED_CHANNELS
    assert build_model("paper", 1550, 6).classifier[0].in_features == 1550
    before, after = _logits_before_and_after_a_texture_change(cell)
    assert not torch.allclose(before, after)
    spectral = RSNet(replace(PRESETS["cell"], classifier_reads_trunk=False), 61, 8)
    before, after = _logits_before_and_after_a_texture_change(spectral)
    assert torch.equal(before, after)


def test_checkpoint_config_without_the_classifier_field_is_a_spectrum_classifier():
    cfg = build_model("cell", 61, 8).config()
    del cfg["preset"]["classifier_reads_trunk"]  # written before the field existed
    assert model_from_config(cfg).classifier[0].in_features == 61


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
