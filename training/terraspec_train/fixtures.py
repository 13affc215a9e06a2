"""Contract test fixtures for the daemon: a valid v3, v2 and v1 model, the valid model
with an output the contract does not know, and single-fault variants
(docs/model-contract.md lists them)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import torch

from terraspec_train import calibrate, contract
from terraspec_train.aliases import Json
from terraspec_train.context import CONTEXT_FIELDS
from terraspec_train.data.conditions import CONDITIONS
from terraspec_train.data.manifest import GENERATOR_VERSION
from terraspec_train.data.spectra import TRAINED_CLASSES, WAVELENGTHS_NM, load_library
from terraspec_train.export import export_model, to_onnx
from terraspec_train.model import EMBEDDING_DIM, RSNet, build_model, friction_prior_table

#: Files written by `write_fixtures`, each breaking exactly one contract rule (except
#: the four valid ones).
FIXTURE_FILES = (
    "valid.onnx", "valid-v2.onnx", "valid-v1.onnx", "extra-output.onnx", "wrong-input-name.onnx",
    "wrong-input-dtype.onnx",
    "missing-metadata.onnx", "bad-metadata.onnx", "wrong-output-shape.onnx", "wrong-output-name.onnx",
    "missing-output.onnx", "truncated.onnx",
    "wrong-context-width.onnx", "unknown-context-field.onnx", "missing-condition-output.onnx",
    "missing-context-input.onnx", "bad-friction-prior.onnx", "bad-novelty.onnx", "bad-covariance.onnx",
    "missing-embedding.onnx", "bad-embedding-width.onnx", "bad-calibration.onnx",
    "novelty-reference.json",
)
#: R of the fixtures' log2_exposure_rel (seconds x gain), a typical daylight exposure.
FIXTURE_REFERENCE_EXPOSURE = 0.002


def fixture_info(seed: int, version: str = contract.CONTRACT_VERSION) -> contract.ModelInfo:
    """Real classes, wavelengths, library-mean prototypes and the literature friction
    prior; residual covariance and novelty from the library spectra; empty metrics."""
    classes = list(TRAINED_CLASSES)
    lib = load_library()
    protos = lib.prototypes(classes)
    b = WAVELENGTHS_NM.size
    base: Json = {"wavelengths_nm": WAVELENGTHS_NM.tolist(), "classes": classes,
                  "class_prototypes": protos.tolist(), "input_hw": (48, 48), "preset": "cell", "metrics": {},
                  "dataset": {"generator_version": GENERATOR_VERSION, "seed": seed, "hash": "", "sizes": {}}}
    if version == "1":
        return contract.ModelInfo(**base, version="1")
    rng = np.random.default_rng(seed)
    spectra = protos[rng.integers(0, len(classes), 400)] * np.exp(rng.normal(0, 0.2, (400, 1)))
    spectra = spectra + rng.normal(0, 0.01, (400, b))
    cov = (np.eye(b) * 1e-4).tolist()
    novelty = calibrate.round_json(calibrate.novelty_stats(spectra))
    assert isinstance(novelty, dict)
    v3: Json = {}
    if version == "3":
        d = EMBEDDING_DIM
        v3 = {"embedding": {"width": d, "source": "fixture: a random orthonormal projection of the pooled trunk",
                            "mean": [0.0] * d, "scale": [1.0] * d},
              "calibration": {"method": "temperature", "class_temperature": 1.5, "condition_temperature": 1.25}}
    return contract.ModelInfo(**base, version=version, context_fields=list(CONTEXT_FIELDS),
                              context_reference_exposure=FIXTURE_REFERENCE_EXPOSURE, conditions=list(CONDITIONS),
                              friction_prior=friction_prior_table(classes, list(CONDITIONS)),
                              residual_covariance=cov, novelty=novelty, **v3)


def _variant(valid: onnx.ModelProto, edit: Callable[[onnx.ModelProto], None]) -> onnx.ModelProto:
    m = onnx.ModelProto()
    m.CopyFrom(valid)
    edit(m)
    return m


def _rename_input(m: onnx.ModelProto) -> None:
    inp = next(i for i in m.graph.input if i.name == contract.INPUT_NAME)
    inp.name = "image"
    for node in m.graph.node:
        node.input[:] = ["image" if i == contract.INPUT_NAME else i for i in node.input]


def _rename_output(name: str, to: str) -> Callable[[onnx.ModelProto], None]:
    def edit(m: onnx.ModelProto) -> None:
        next(o for o in m.graph.output if o.name == name).name = to
        for node in m.graph.node:
            node.input[:] = [to if i == name else i for i in node.input]
            node.output[:] = [to if o == name else o for o in node.output]
    return edit


def _float_input(m: onnx.ModelProto) -> None:
    next(i for i in m.graph.input if i.name == contract.INPUT_NAME).type.tensor_type.elem_type = onnx.TensorProto.FLOAT


def _edit_meta(key: str, value: str | None) -> Callable[[onnx.ModelProto], None]:
    def edit(m: onnx.ModelProto) -> None:
        props = {p.key: p.value for p in m.metadata_props}
        if value is None:
            props.pop(key)
        else:
            props[key] = value
        contract.set_metadata(m, props)
    return edit


def _drop_output(name: str) -> Callable[[onnx.ModelProto], None]:
    def edit(m: onnx.ModelProto) -> None:
        keep = [o for o in m.graph.output if o.name != name]
        del m.graph.output[:]
        m.graph.output.extend(keep)
    return edit


def _add_output(of: str, extra: str) -> Callable[[onnx.ModelProto], None]:
    """A further output `extra`, the negated `of` (same shape): a debugging head the
    contract does not know."""
    def edit(m: onnx.ModelProto) -> None:
        out = onnx.ValueInfoProto()
        out.CopyFrom(next(o for o in m.graph.output if o.name == of))
        out.name = extra
        m.graph.output.append(out)
        m.graph.node.append(onnx.helper.make_node("Neg", [of], [extra], name=f"fixture_{extra}"))
    return edit


def _context_as_constant(m: onnx.ModelProto) -> None:
    """Remove the `context` input: feed the graph a zero [1, K] constant instead."""
    ctx = next(i for i in m.graph.input if i.name == contract.CONTEXT_NAME)
    k = ctx.type.tensor_type.shape.dim[1].dim_value
    m.graph.input.remove(ctx)
    m.graph.initializer.append(onnx.numpy_helper.from_array(np.zeros((1, k), np.float32), contract.CONTEXT_NAME))


def write_fixtures(out: Path, seed: int = 0) -> list[Path]:
    """Write FIXTURE_FILES into `out`; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    info = fixture_info(seed)
    classes = list(info.classes)
    model = build_model("cell", len(info.wavelengths_nm), len(classes), classes, list(info.conditions))
    model.context_reference = info.context_reference_exposure
    export_model(model, fixture_info(seed, "1"), out / "valid-v1.onnx", seed)
    export_model(model, fixture_info(seed, "2"), out / "valid-v2.onnx", seed)
    _fixture_embedding_and_calibration(model, info)
    export_model(model, info, out / "valid.onnx", seed)
    valid = onnx.load(str(out / "valid.onnx"))
    props = contract.metadata_props(info)
    wider = to_onnx(build_model("cell", len(info.wavelengths_nm) + 3, len(classes), classes, list(info.conditions)))
    contract.set_metadata(wider, props)
    fields5 = json.dumps([*CONTEXT_FIELDS, "frame_log2_luma"])
    bad_fields = json.dumps([*CONTEXT_FIELDS[:-1], "sun_elevation"])
    prior_short = json.dumps([row[:-1] for row in info.friction_prior])
    nov = dict(info.novelty)
    nov.pop("quantiles")
    # Symmetric with a positive diagonal, yet indefinite: bands 0 and 1 "correlate" by 5.
    indefinite = [list(row) for row in info.residual_covariance]
    indefinite[0][1] = indefinite[1][0] = 5 * indefinite[0][0]
    variants = {
        "extra-output.onnx": _variant(valid, _add_output("spectrum", "debug_features")),
        "wrong-input-name.onnx": _variant(valid, _rename_input),
        "wrong-input-dtype.onnx": _variant(valid, _float_input),
        "missing-metadata.onnx": _variant(valid, _edit_meta(contract.KEY_CLASSES, None)),
        "bad-metadata.onnx": _variant(valid, _edit_meta(contract.KEY_WAVELENGTHS,
                                                        json.dumps(WAVELENGTHS_NM[:-1].tolist()))),
        "wrong-output-shape.onnx": wider,
        "wrong-output-name.onnx": _variant(valid, _rename_output("class_logits", "logits")),
        "missing-output.onnx": _variant(valid, _drop_output("friction")),
        "wrong-context-width.onnx": _variant(valid, _edit_meta(contract.KEY_CONTEXT_FIELDS, fields5)),
        "unknown-context-field.onnx": _variant(valid, _edit_meta(contract.KEY_CONTEXT_FIELDS, bad_fields)),
        "missing-condition-output.onnx": _variant(valid, _drop_output("condition_logits")),
        "missing-context-input.onnx": _variant(valid, _context_as_constant),
        "bad-friction-prior.onnx": _variant(valid, _edit_meta(contract.KEY_FRICTION_PRIOR, prior_short)),
        "bad-novelty.onnx": _variant(valid, _edit_meta(contract.KEY_NOVELTY, json.dumps(nov, sort_keys=True))),
        "bad-covariance.onnx": _variant(valid, _edit_meta(contract.KEY_RESIDUAL_COV, json.dumps(indefinite))),
        "missing-embedding.onnx": _variant(valid, _drop_output(contract.EMBEDDING_NAME)),
        "bad-embedding-width.onnx": _variant(valid, _edit_meta(contract.KEY_EMBEDDING, json.dumps(
            dict(info.embedding, width=EMBEDDING_DIM // 2, mean=[0.0] * (EMBEDDING_DIM // 2),
                 scale=[1.0] * (EMBEDDING_DIM // 2)), sort_keys=True))),
        "bad-calibration.onnx": _variant(valid, _edit_meta(contract.KEY_CALIBRATION, json.dumps(
            dict(info.calibration, class_temperature=0.0), sort_keys=True))),
    }
    for name, proto in variants.items():
        onnx.save(proto, str(out / name))
    data = (out / "valid.onnx").read_bytes()
    (out / "truncated.onnx").write_bytes(data[: len(data) // 2])
    _write_novelty_reference(out / "novelty-reference.json", info, seed)
    return [out / f for f in FIXTURE_FILES]


def _fixture_embedding_and_calibration(model: RSNet, info: contract.ModelInfo) -> None:
    """Give the fixture model the temperatures `info` states and a random orthonormal
    embedding projection (a fresh model's is zero)."""
    q, _ = torch.linalg.qr(torch.randn(model.embedding_projection.shape[1], EMBEDDING_DIM))
    with torch.no_grad():
        model.embedding_projection.copy_(q.T)
        model.class_temperature.fill_(float(info.calibration["class_temperature"]))
        model.condition_temperature.fill_(float(info.calibration["condition_temperature"]))


def write_model_novelty_reference(model: Path, out: Path, seed: int = 0) -> None:
    """The novelty reference for a model file's own `terraspec.novelty` (the daemon's
    torch-free contract tests derive their fixtures from the shipped model and check its
    score against `tests/fixtures/novelty-reference.json`, which this writes)."""
    _write_novelty_reference(out, contract.validate_file(model), seed)


def _write_novelty_reference(path: Path, info: contract.ModelInfo, seed: int) -> None:
    """Spectra and their scores under valid.onnx's `terraspec.novelty`, by the reference
    implementation, for other implementations (the daemon's) to match: prototypes at
    several brightnesses, a flat grey and a prototype with an absorption band."""
    protos = np.asarray(info.class_prototypes)
    rng = np.random.default_rng(seed + 1)
    dip = 0.3 * np.exp(-0.5 * ((np.arange(protos.shape[1]) - 30) / 2.0) ** 2)
    spectra = np.concatenate([protos * rng.uniform(0.5, 1.5, (len(protos), 1)), np.full((1, protos.shape[1]), 0.3),
                              np.clip(protos[:1] - dip, 0, 1)]).round(6)
    scores = calibrate.novelty_score(spectra, info.novelty)
    path.write_text(json.dumps({"spectra": spectra.tolist(), "scores": scores.tolist()}) + "\n")
