"""Contract-v1 test fixtures for the daemon: one valid model and single-fault variants."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import onnx
import torch

from terraspec_train import contract
from terraspec_train.data.manifest import GENERATOR_VERSION
from terraspec_train.data.spectra import TRAINED_CLASSES, WAVELENGTHS_NM, load_library
from terraspec_train.export import export_model, to_onnx
from terraspec_train.model import build_model

#: Files written by `write_fixtures`, each breaking exactly one contract rule (except valid).
FIXTURE_FILES = (
    "valid.onnx", "wrong-input-name.onnx", "wrong-input-dtype.onnx", "missing-metadata.onnx",
    "bad-metadata.onnx", "wrong-output-shape.onnx", "missing-output.onnx", "truncated.onnx",
)


def fixture_info(seed: int) -> contract.ModelInfo:
    """Real classes, wavelengths and library-mean prototypes; empty metrics (untrained)."""
    classes = list(TRAINED_CLASSES)
    protos = load_library().prototypes(classes)
    return contract.ModelInfo(
        wavelengths_nm=WAVELENGTHS_NM.tolist(), classes=classes, class_prototypes=protos.tolist(),
        input_hw=(48, 48), preset="cell", metrics={},
        dataset={"generator_version": GENERATOR_VERSION, "seed": seed, "hash": "", "sizes": {}},
    )


def _variant(valid: onnx.ModelProto, edit: Callable[[onnx.ModelProto], None]) -> onnx.ModelProto:
    m = onnx.ModelProto()
    m.CopyFrom(valid)
    edit(m)
    return m


def _rename_input(m: onnx.ModelProto) -> None:
    old = m.graph.input[0].name
    m.graph.input[0].name = "image"
    for node in m.graph.node:
        node.input[:] = ["image" if i == old else i for i in node.input]


def _float_input(m: onnx.ModelProto) -> None:
    m.graph.input[0].type.tensor_type.elem_type = onnx.TensorProto.FLOAT


def _drop_meta(m: onnx.ModelProto) -> None:
    keep = [(p.key, p.value) for p in m.metadata_props if p.key != contract.KEY_CLASSES]
    contract.set_metadata(m, dict(keep))


def _short_wavelengths(m: onnx.ModelProto) -> None:
    props = {p.key: p.value for p in m.metadata_props}
    props[contract.KEY_WAVELENGTHS] = json.dumps(WAVELENGTHS_NM[:-1].tolist())
    contract.set_metadata(m, props)


def _drop_friction(m: onnx.ModelProto) -> None:
    keep = [o for o in m.graph.output if o.name != "friction"]
    del m.graph.output[:]
    m.graph.output.extend(keep)


def write_fixtures(out: Path, seed: int = 0) -> list[Path]:
    """Write FIXTURE_FILES into `out`; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    info = fixture_info(seed)
    model = build_model("cell", len(info.wavelengths_nm), len(info.classes))
    export_model(model, info, out / "valid.onnx", seed)
    valid = onnx.load(str(out / "valid.onnx"))
    props = contract.metadata_props(info)
    wider = to_onnx(build_model("cell", len(info.wavelengths_nm) + 3, len(info.classes)))
    contract.set_metadata(wider, props)
    variants = {
        "wrong-input-name.onnx": _variant(valid, _rename_input),
        "wrong-input-dtype.onnx": _variant(valid, _float_input),
        "missing-metadata.onnx": _variant(valid, _drop_meta),
        "bad-metadata.onnx": _variant(valid, _short_wavelengths),
        "wrong-output-shape.onnx": wider,
        "missing-output.onnx": _variant(valid, _drop_friction),
    }
    for name, proto in variants.items():
        onnx.save(proto, str(out / name))
    data = (out / "valid.onnx").read_bytes()
    (out / "truncated.onnx").write_bytes(data[: len(data) // 2])
    return [out / f for f in FIXTURE_FILES]
