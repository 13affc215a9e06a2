"""Model contract v1 between terraspec-train and the terraspec daemon.

See docs/model-contract.md. One uint8 NHWC input `rgb`; three float outputs
`spectrum` [N, B], `class_logits` [N, C], `friction` [N, 2]; string metadata_props.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import onnx

CONTRACT_VERSION = "1"
INPUT_NAME = "rgb"
OUTPUT_NAMES = ("spectrum", "class_logits", "friction")
MIN_OPSET = 17
MAX_CLASSES = 16

KEY_CONTRACT = "terraspec.contract"
KEY_WAVELENGTHS = "terraspec.wavelengths_nm"
KEY_CLASSES = "terraspec.classes"
KEY_PROTOTYPES = "terraspec.class_prototypes"
KEY_INPUT_HW = "terraspec.input_hw"
KEY_PRESET = "terraspec.preset"
KEY_METRICS = "terraspec.metrics"
KEY_DATASET = "terraspec.dataset"
METADATA_KEYS = (
    KEY_CONTRACT, KEY_WAVELENGTHS, KEY_CLASSES, KEY_PROTOTYPES,
    KEY_INPUT_HW, KEY_PRESET, KEY_METRICS, KEY_DATASET,
)


@dataclass(frozen=True)
class ModelInfo:
    """What a contract-v1 model declares about itself (parsed metadata_props)."""

    wavelengths_nm: list[float]
    classes: list[str]
    class_prototypes: list[list[float]]
    input_hw: tuple[int, int]
    preset: str
    metrics: dict
    dataset: dict


class ContractError(ValueError):
    """A model violates contract v1; the message names the broken rule."""


def metadata_props(info: ModelInfo) -> dict[str, str]:
    """Serialize `info` to the contract's metadata_props (all values are strings)."""
    return {
        KEY_CONTRACT: CONTRACT_VERSION,
        KEY_WAVELENGTHS: json.dumps([float(w) for w in info.wavelengths_nm]),
        KEY_CLASSES: json.dumps(list(info.classes)),
        KEY_PROTOTYPES: json.dumps([[round(float(v), 6) for v in row] for row in info.class_prototypes]),
        KEY_INPUT_HW: json.dumps(list(info.input_hw)),
        KEY_PRESET: info.preset,
        KEY_METRICS: json.dumps(info.metrics, sort_keys=True),
        KEY_DATASET: json.dumps(info.dataset, sort_keys=True),
    }


def set_metadata(model: onnx.ModelProto, props: dict[str, str]) -> None:
    """Replace the model's metadata_props with `props`."""
    del model.metadata_props[:]
    for k, v in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v


def _dims(vi: onnx.ValueInfoProto) -> list[int | str]:
    return [d.dim_param if d.HasField("dim_param") else d.dim_value
            for d in vi.type.tensor_type.shape.dim]


def _parse_metadata(model: onnx.ModelProto) -> ModelInfo:
    props = {p.key: p.value for p in model.metadata_props}
    missing = [k for k in METADATA_KEYS if k not in props]
    if missing:
        raise ContractError(f"missing metadata_props: {missing}")
    if props[KEY_CONTRACT] != CONTRACT_VERSION:
        raise ContractError(f"{KEY_CONTRACT} is {props[KEY_CONTRACT]!r}, expected {CONTRACT_VERSION!r}")
    try:
        parsed = {k: json.loads(props[k]) for k in METADATA_KEYS if k not in (KEY_CONTRACT, KEY_PRESET)}
    except json.JSONDecodeError as e:
        raise ContractError(f"metadata is not valid JSON: {e}") from e
    hw = parsed[KEY_INPUT_HW]
    return ModelInfo(parsed[KEY_WAVELENGTHS], parsed[KEY_CLASSES], parsed[KEY_PROTOTYPES],
                     (int(hw[0]), int(hw[1])), props[KEY_PRESET], parsed[KEY_METRICS], parsed[KEY_DATASET])


def _check_io(model: onnx.ModelProto, info: ModelInfo) -> None:
    g = model.graph
    inits = {i.name for i in g.initializer}
    inputs = [i for i in g.input if i.name not in inits]
    if [i.name for i in inputs] != [INPUT_NAME]:
        raise ContractError(f"inputs are {[i.name for i in inputs]}, expected ['{INPUT_NAME}']")
    inp = inputs[0]
    if inp.type.tensor_type.elem_type != onnx.TensorProto.UINT8:
        raise ContractError(f"input {INPUT_NAME} must be uint8")
    d = _dims(inp)
    if len(d) != 4 or not isinstance(d[0], str) or d[1:] != [*info.input_hw, 3]:
        raise ContractError(f"input dims {d}, expected [N, {info.input_hw[0]}, {info.input_hw[1]}, 3]")
    outs = {o.name: o for o in g.output}
    if sorted(outs) != sorted(OUTPUT_NAMES):
        raise ContractError(f"outputs are {sorted(outs)}, expected {sorted(OUTPUT_NAMES)}")
    b, c = len(info.wavelengths_nm), len(info.classes)
    for name, width in zip(OUTPUT_NAMES, (b, c, 2)):
        o = outs[name]
        if o.type.tensor_type.elem_type != onnx.TensorProto.FLOAT:
            raise ContractError(f"output {name} must be float32")
        od = _dims(o)
        if len(od) != 2 or od[1] != width:
            raise ContractError(f"output {name} dims {od}, expected [N, {width}]")


def validate(model: onnx.ModelProto) -> ModelInfo:
    """Check a loaded model against contract v1 and return its parsed metadata.

    Raises ContractError naming the first rule that fails.
    """
    opset = max((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), default=0)
    if opset < MIN_OPSET:
        raise ContractError(f"opset {opset} < {MIN_OPSET}")
    info = _parse_metadata(model)
    b, c = len(info.wavelengths_nm), len(info.classes)
    if not 1 <= c <= MAX_CLASSES:
        raise ContractError(f"{c} classes, expected 1..{MAX_CLASSES}")
    if len(info.class_prototypes) != c or any(len(r) != b for r in info.class_prototypes):
        raise ContractError(f"class_prototypes must be {c}x{b}")
    _check_io(model, info)
    return info


def validate_file(path: Path) -> ModelInfo:
    """Load an ONNX file and validate it (see `validate`)."""
    try:
        model = onnx.load(str(path))
    except Exception as e:  # onnx raises DecodeError and others for corrupt files
        raise ContractError(f"{path}: not a readable ONNX model: {e}") from e
    return validate(model)
