"""RS-Net shapes, trunk loading, ONNX export, contract v2 and v1, and the fixtures."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from terraspec_train import contract
from terraspec_train.export import ATOL, max_abs_diff, to_onnx
from terraspec_train.fixtures import FIXTURE_FILES, write_fixtures
from terraspec_train.model import (
    FUSED_CHANNELS,
    PRESETS,
    TRUNK_STATS,
    RSNet,
    build_model,
    friction_prior_table,
    load_densenet_trunk,
    model_from_config,
)

CLASSES = ["asphalt", "concrete", "gravel", "sand", "soil", "grass", "mulch", "tile"]
CONDS = ["dry", "wet", "icy"]


def _ctx(n: int) -> torch.Tensor:
    return torch.zeros(n, 4)


def test_cell_outputs_and_range():
    m = build_model("cell", 61, 8, CLASSES, CONDS).eval()
    with torch.no_grad():
        s, c, k, f = m(torch.rand(3, 3, 48, 48), _ctx(3))
    assert s.shape == (3, 61) and c.shape == (3, 8) and k.shape == (3, 3) and f.shape == (3, 2)
    assert float(s.min()) >= 0 and float(s.max()) <= 1


def test_friction_prior_table_is_the_literature_midpoints():
    prior = friction_prior_table(CLASSES, CONDS)
    assert np.asarray(prior).shape == (8, 3)
    assert prior[0] == [0.8, 0.575, 0.125]  # asphalt: dry 0.70-0.90, wet 0.45-0.70, icy 0.05-0.20
    assert prior[5] == [0.45, 0.275, 0.1]  # grass
    assert all(row[0] > row[1] > row[2] or row[0] == row[1] > row[2] for row in prior)
    assert friction_prior_table(["brick"], CONDS) == [[0.0, 0.0, 0.0]]  # not in the table: residual only


def test_friction_mean_is_the_expected_prior_plus_residual():
    m = build_model("cell", 61, 8, CLASSES, CONDS).eval()
    x = torch.rand(4, 3, 48, 48)
    with torch.no_grad():
        o = m.forward_all(x, _ctx(4))
        pc, pm = torch.softmax(o["class_logits"], 1), torch.softmax(o["condition_logits"], 1)
        expect = torch.einsum("nc,cm,nm->n", pc, m.friction_prior, pm)
    # The residual head starts at 0 and the variance at sigma ~0.08.
    torch.testing.assert_close(o["friction"][:, 0], expect)
    torch.testing.assert_close(o["friction"][:, 1], torch.full((4,), -5.0))


def test_context_changes_the_spectrum_only_once_trained():
    m = build_model("cell", 61, 8, CLASSES, CONDS).eval()
    x = torch.rand(2, 3, 48, 48)
    ctx = torch.tensor([[1.5, 0.3, -0.2, 1.0], [0.0, 0.0, 0.0, 0.0]])
    with torch.no_grad():
        a, b = m(x, ctx)[0], m(x, _ctx(2))[0]
    torch.testing.assert_close(a, b)  # zero-initialised: a warm start begins as the v1 model
    torch.nn.init.normal_(m.context_to_hidden.weight)
    with torch.no_grad():
        assert not torch.allclose(m(x, ctx)[0], m(x, _ctx(2))[0])


def test_paper_preset_matches_authors_code():
    m = build_model("paper", 1550, 6).eval()
    assert m.fc1.in_features == 5184 and m.fc1.out_features == 1550 and m.fc2.out_features == 1550
    assert m.conv1.in_channels == 160 and m.conv1.padding == (0, 0)
    with torch.no_grad():
        s = m(torch.rand(1, 3, 224, 224), _ctx(1))[0]
    assert s.shape == (1, 1550) and float(s.min()) >= 0
    assert m.class_head == "spectrum"


def _logits_before_and_after_a_texture_change(model: RSNet) -> tuple[torch.Tensor, torch.Tensor]:
    """Class logits with the spectrum head's output pinned, before and after scaling the
    fused trunk features (a change of texture statistics the spectrum cannot see)."""
    model.eval()
    x = torch.rand(2, 3, 48, 48)
    model.fc2.register_forward_hook(lambda _m, _i, out: torch.zeros_like(out))
    with torch.no_grad():
        before = model(x, _ctx(2))[1]
        model.trunk.register_forward_hook(lambda _m, _i, out: out * 1.5)
        after = model(x, _ctx(2))[1]
    return before, after


def test_cell_classifier_reads_texture_and_a_spectrum_classifier_does_not():
    cell = build_model("cell", 61, 8)
    assert cell.classifier[0].in_features == 61 + TRUNK_STATS * FUSED_CHANNELS
    assert cell.classifier_spec[0].in_features == 61 and cell.class_head == "trunk"
    before, after = _logits_before_and_after_a_texture_change(cell)
    assert not torch.allclose(before, after)
    spectral = RSNet(replace(PRESETS["cell"], classifier_reads_trunk=False), 61, 8)
    assert spectral.class_head == "spectrum"
    before, after = _logits_before_and_after_a_texture_change(spectral)
    assert torch.equal(before, after)


def test_checkpoint_config_round_trips_the_v2_fields():
    m = build_model("cell", 61, 8, CLASSES, CONDS, class_head="spectrum")
    m.context_reference = 0.0021
    cfg = m.config()
    again = model_from_config(cfg)
    assert again.class_head == "spectrum" and again.context_reference == 0.0021
    assert torch.equal(again.friction_prior, m.friction_prior)
    del cfg["preset"]["classifier_reads_trunk"], cfg["class_head"]  # written before the fields existed
    assert model_from_config(cfg).class_head == "spectrum"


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


def test_onnx_matches_pytorch_on_both_inputs_and_as_v1():
    m = build_model("cell", 61, 8, CLASSES, CONDS).eval()
    torch.nn.init.normal_(m.context_to_hidden.weight, std=0.1)
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (5, 48, 48, 3), dtype=np.uint8)
    ctx = rng.normal(0, 1, (5, 4)).astype(np.float32)
    assert max_abs_diff(m, to_onnx(m).SerializeToString(), rgb, ctx) < ATOL
    assert max_abs_diff(m, to_onnx(m, "1").SerializeToString(), rgb) < ATOL


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    out = tmp_path_factory.mktemp("fixtures")
    write_fixtures(out)
    return out


def test_fixture_files(fixtures):
    assert sorted(p.name for p in fixtures.iterdir()) == sorted(FIXTURE_FILES)


def test_valid_fixture_follows_contract_v3(fixtures):
    info = contract.validate_file(fixtures / "valid.onnx")
    assert info.version == "3" and len(info.wavelengths_nm) == 61 and info.input_hw == (48, 48)
    assert len(info.classes) == 8 and np.asarray(info.class_prototypes).shape == (8, 61) and info.preset == "cell"
    assert info.context_fields == ["log2_exposure_rel", "log2_wb_r", "log2_wb_b", "metadata_valid"]
    assert info.conditions == CONDS and np.asarray(info.friction_prior).shape == (8, 3)
    assert np.asarray(info.residual_covariance).shape == (61, 61) and info.context_reference_exposure > 0
    assert info.novelty["kind"] == "pca_mahalanobis"
    assert info.embedding["width"] == 64 and len(info.embedding["scale"]) == 64
    assert info.calibration["class_temperature"] == 1.5
    sess = ort.InferenceSession(str(fixtures / "valid.onnx"))
    out = sess.run(None, {"rgb": np.zeros((3, 48, 48, 3), np.uint8), "context": np.zeros((3, 4), np.float32)})
    assert [o.shape for o in out] == [(3, 61), (3, 8), (3, 3), (3, 2), (3, 64)]
    assert [o.name for o in sess.get_outputs()] == list(contract.OUTPUT_NAMES)
    assert [i.name for i in sess.get_inputs()] == ["rgb", "context"]


def test_valid_v2_fixture_follows_contract_v2(fixtures):
    info = contract.validate_file(fixtures / "valid-v2.onnx")
    assert info.version == "2" and info.embedding == {} and info.calibration == {}
    sess = ort.InferenceSession(str(fixtures / "valid-v2.onnx"))
    assert [o.name for o in sess.get_outputs()] == list(contract.OUTPUT_NAMES_V2)


def test_the_shipped_temperature_divides_the_logits(fixtures):
    """valid.onnx and valid-v2.onnx are one network; v3's logits are v2's over its temperatures."""
    feeds = {"rgb": np.random.default_rng(1).integers(0, 256, (4, 48, 48, 3), dtype=np.uint8),
             "context": np.zeros((4, 4), np.float32)}
    names = ["class_logits", "condition_logits"]
    v3 = ort.InferenceSession(str(fixtures / "valid.onnx")).run(names, feeds)
    v2 = ort.InferenceSession(str(fixtures / "valid-v2.onnx")).run(names, feeds)
    assert np.allclose(v3[0] * 1.5, v2[0], atol=1e-5) and np.allclose(v3[1] * 1.25, v2[1], atol=1e-5)


def test_valid_v1_fixture_follows_contract_v1(fixtures):
    info = contract.validate_file(fixtures / "valid-v1.onnx")
    assert info.version == "1" and info.context_fields == [] and info.conditions == []
    sess = ort.InferenceSession(str(fixtures / "valid-v1.onnx"))
    out = sess.run(None, {"rgb": np.zeros((2, 48, 48, 3), np.uint8)})
    assert [o.shape for o in out] == [(2, 61), (2, 8), (2, 2)]
    assert [o.name for o in sess.get_outputs()] == list(contract.OUTPUT_NAMES_V1)


def test_v1_metadata_under_a_v2_graph_is_rejected(fixtures):
    v1_props = {p.key: p.value for p in onnx.load(str(fixtures / "valid-v1.onnx")).metadata_props}
    m = onnx.load(str(fixtures / "valid.onnx"))
    contract.set_metadata(m, v1_props)
    with pytest.raises(contract.ContractError, match="input context is not in contract 1"):
        contract.validate(m)
    props = {**v1_props, contract.KEY_CONTRACT: "4"}
    contract.set_metadata(m, props)
    with pytest.raises(contract.ContractError, match="expected one of"):
        contract.validate(m)


def test_an_unknown_output_is_allowed_and_changes_no_contract_output(fixtures):
    assert contract.validate_file(fixtures / "extra-output.onnx") == contract.validate_file(fixtures / "valid.onnx")
    feeds = {"rgb": np.full((2, 48, 48, 3), 90, np.uint8), "context": np.ones((2, 4), np.float32)}
    valid = ort.InferenceSession(str(fixtures / "valid.onnx")).run(list(contract.OUTPUT_NAMES), feeds)
    sess = ort.InferenceSession(str(fixtures / "extra-output.onnx"))
    assert [o.name for o in sess.get_outputs()] == [*contract.OUTPUT_NAMES, "debug_features"]
    extra = sess.run([*contract.OUTPUT_NAMES, "debug_features"], feeds)
    assert all(np.array_equal(a, b) for a, b in zip(valid, extra[:-1], strict=True))
    assert np.array_equal(extra[-1], -extra[0])


def _with_output(model: onnx.ModelProto, name: str, width: int | str) -> onnx.ModelProto:
    """`model` declaring a further output `name` of shape [N, width] (no node makes it: the
    validator reads declarations only)."""
    m = onnx.ModelProto()
    m.CopyFrom(model)
    m.graph.output.append(onnx.helper.make_tensor_value_info(name, onnx.TensorProto.FLOAT, ["N", width]))
    return m


def test_an_embedding_is_optional_at_a_fixed_width_in_v2(fixtures):
    valid = onnx.load(str(fixtures / "valid-v2.onnx"))
    contract.validate(_with_output(valid, "embedding", 16))
    with pytest.raises(contract.ContractError, match=r"output embedding dims \['N', 'D'\], expected \[N, D\]"):
        contract.validate(_with_output(valid, "embedding", "D"))


@pytest.mark.parametrize("name,needle", [
    ("wrong-input-name.onnx",
     "input rgb is missing: contract 3 requires it (the model's inputs: ['context', 'image'])"),
    ("wrong-input-dtype.onnx", "must be uint8"),
    ("missing-metadata.onnx", "terraspec.classes"),
    ("bad-metadata.onnx", "class_prototypes must be 8x60"),
    ("wrong-output-shape.onnx", "output spectrum dims"),
    ("wrong-output-name.onnx", "output class_logits is missing: contract 3 requires it (the model's outputs: "
                               "['condition_logits', 'embedding', 'friction', 'logits', 'spectrum'])"),
    ("missing-output.onnx", "output friction is missing: contract 3 requires it"),
    ("truncated.onnx", "not a readable ONNX model"),
    ("wrong-context-width.onnx", "input context dims ['N', 4], expected [N, 5]"),
    ("unknown-context-field.onnx", "unknown fields ['sun_elevation']"),
    ("missing-condition-output.onnx", "output condition_logits is missing: contract 3 requires it"),
    ("missing-context-input.onnx", "input context is missing: contract 3 requires it (the model's inputs: ['rgb'])"),
    ("bad-friction-prior.onnx", "terraspec.friction_prior must be 8x3"),
    ("bad-novelty.onnx", "terraspec.novelty lacks ['quantiles']"),
    ("bad-covariance.onnx", "terraspec.residual_covariance must be positive semi-definite"),
    ("missing-embedding.onnx", "output embedding is missing: contract 3 requires it"),
    ("bad-embedding-width.onnx", "output embedding dims ['N', 64], expected [N, 32] (terraspec.embedding.width)"),
    ("bad-calibration.onnx", "terraspec.calibration.class_temperature must be a positive number"),
])
def test_broken_fixture_fails_for_its_reason(fixtures, name, needle):
    with pytest.raises(contract.ContractError) as e:
        contract.validate_file(fixtures / name)
    assert needle in str(e.value)


def test_predictor_runs_v2_and_v1_files(fixtures):
    from terraspec_train.predict import load_predictor, predict_all

    rgb = np.zeros((3, 48, 48, 3), np.uint8)
    arrays: dict[str, np.ndarray] = {
        "exposure_s": np.full(3, 0.004, np.float32), "analog_gain": np.ones(3, np.float32),
        "digital_gain": np.ones(3, np.float32), "wb_gains": np.tile(np.array([2.0, 1.0, 1.5], np.float32), (3, 1)),
        "label": np.zeros(3)}
    v2 = load_predictor(fixtures / "valid.onnx", threads=1)
    ctx = v2.context(arrays)
    assert ctx is not None
    assert v2.version == "3" and ctx.shape == (3, 4) and np.allclose(ctx[:, 0], np.log2(0.004 / 0.002))
    s, c, f, m = predict_all(v2, rgb, ctx)
    assert s.shape == (3, 61) and c.shape == (3, 8) and f.shape == (3, 2) and m.shape == (3, 3)
    v1 = load_predictor(fixtures / "valid-v1.onnx", threads=1)
    assert v1.version == "1" and v1.context(arrays) is None
    s, c, f, m = predict_all(v1, rgb, None)
    assert s.shape == (3, 61) and f.shape == (3, 2) and m.shape == (3, 0)


def test_add_embedding_exposes_the_pooled_trunk_features_and_changes_nothing_else(tmp_path):
    from terraspec_train.embedding import EMBEDDING_KEY, add_embedding, with_embedding
    from terraspec_train.fixtures import fixture_info

    info = fixture_info(0, "2")
    m = build_model("cell", len(info.wavelengths_nm), len(info.classes), info.classes, info.conditions).eval()
    src = tmp_path / "m.onnx"
    proto = to_onnx(m, "2")
    contract.set_metadata(proto, contract.metadata_props(info))
    onnx.save(proto, src)
    width = add_embedding(src, tmp_path / "e.onnx")
    assert width == FUSED_CHANNELS
    out = onnx.load(tmp_path / "e.onnx")
    assert EMBEDDING_KEY in {p.key for p in out.metadata_props}
    assert len(out.metadata_props) == len(proto.metadata_props) + 1
    rgb = np.random.default_rng(1).integers(0, 256, (3, 48, 48, 3), dtype=np.uint8)
    ctx = np.zeros((3, m.n_context), dtype=np.float32)
    (emb,) = ort.InferenceSession(out.SerializeToString()).run(["embedding"], {"rgb": rgb, "context": ctx})
    with torch.no_grad():
        x = torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255.0
        want = m.features(x).mean(dim=(2, 3)).numpy()
    np.testing.assert_allclose(emb, want, atol=ATOL)
    with pytest.raises(ValueError, match="already has an output named embedding"):
        with_embedding(out)
