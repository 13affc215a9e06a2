"""Model contract v3 (and v2, v1) between terraspec-train and the terraspec daemon.

See docs/model-contract.md. The graph's inputs and outputs are one named table, `INPUTS`
and `OUTPUTS` (the same as `models/model-io.json` and the daemon's
`daemon/src/inference/io_table.rs`). v2: inputs uint8 NHWC `rgb` and float32 `context`
[N, K]; outputs `spectrum` [N, B], `class_logits` [N, C], `condition_logits` [N, M],
`friction` [N, 2], optionally `embedding` [N, D]; any other output is allowed and ignored.
v3 is v2 with the `embedding` required (D <= MAX_EMBEDDING, described by
`terraspec.embedding`) and calibrated logits (`terraspec.calibration`). String
metadata_props. v1 (still accepted): input `rgb` only; outputs `spectrum`,
`class_logits`, `friction`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path

import numpy as np
import onnx

from terraspec_train.aliases import Json
from terraspec_train.context import KNOWN_FIELDS

CONTRACT_VERSION = "3"
SUPPORTED_VERSIONS = ("1", "2", "3")


@dataclass(frozen=True)
class TensorSpec:
    """What the contract says of one graph input or output."""

    name: str
    #: ONNX element type: "uint8" or "float32".
    element: str
    #: Shape of one row (one patch): "[H, W, 3]", "[K]", "[B]", "[C]", "[M]", "[2]" or "[D]"
    #: (D: the width contract 3's `terraspec.embedding` states; before v3 the graph's own).
    row: str
    #: The first contract version that has it.
    since: int
    #: The first contract version whose models must have it (None: none must).
    required_since: int | None

    def required_in(self, version: str) -> bool:
        """Whether a model of contract `version` must have it."""
        return self.required_since is not None and self.required_since <= int(version)


#: The graph's inputs: a model has each required one of its version and no other.
INPUTS = (
    TensorSpec("rgb", "uint8", "[H, W, 3]", 1, 1),
    TensorSpec("context", "float32", "[K]", 2, 2),
)
#: The graph's outputs, in export order: each required one of the model's version must be
#: there; one the contract does not know is allowed (the daemon ignores it).
OUTPUTS = (
    TensorSpec("spectrum", "float32", "[B]", 1, 1),
    TensorSpec("class_logits", "float32", "[C]", 1, 1),
    TensorSpec("condition_logits", "float32", "[M]", 2, 2),
    TensorSpec("friction", "float32", "[2]", 1, 1),
    TensorSpec("embedding", "float32", "[D]", 2, 3),
)


def tensor_specs(table: tuple[TensorSpec, ...], version: str) -> tuple[TensorSpec, ...]:
    """The entries of `table` (INPUTS or OUTPUTS) that contract `version` has."""
    return tuple(s for s in table if s.since <= int(version))


def _required(table: tuple[TensorSpec, ...], version: str) -> tuple[str, ...]:
    return tuple(s.name for s in tensor_specs(table, version) if s.required_in(version))


INPUT_NAME, CONTEXT_NAME = _required(INPUTS, "2")
#: The outputs `export` writes for a v2 graph, in their order.
OUTPUT_NAMES_V2 = _required(OUTPUTS, "2")
#: The outputs `export` writes for a v3 graph (the embedding last).
OUTPUT_NAMES = _required(OUTPUTS, "3")
#: The contract's name of the embedding output (required from v3).
EMBEDDING_NAME = OUTPUT_NAMES[-1]
OUTPUT_NAMES_V1 = _required(OUTPUTS, "1")
_ELEMENTS = {"uint8": onnx.TensorProto.UINT8, "float32": onnx.TensorProto.FLOAT}
MIN_OPSET = 17
MAX_CLASSES = 16
MAX_CONDITIONS = 8
MAX_CONTEXT = 16
#: Widest embedding contract v3 allows.
MAX_EMBEDDING = 64
#: Relative asymmetry a residual covariance may have.
SYMMETRY_TOL = 1e-6
#: Ridge (relative to the mean diagonal) the daemon adds to the residual covariance before
#: its Cholesky factorisation (`map/src/spectral_noise.rs`): a negative eigenvalue beyond
#: it fails the contract.
COV_RIDGE = 1e-4

KEY_CONTRACT = "terraspec.contract"
KEY_WAVELENGTHS = "terraspec.wavelengths_nm"
KEY_CLASSES = "terraspec.classes"
KEY_PROTOTYPES = "terraspec.class_prototypes"
KEY_INPUT_HW = "terraspec.input_hw"
KEY_PRESET = "terraspec.preset"
KEY_METRICS = "terraspec.metrics"
KEY_DATASET = "terraspec.dataset"
KEY_CONTEXT_FIELDS = "terraspec.context_fields"
KEY_CONTEXT_REF = "terraspec.context_reference_exposure"
KEY_CONDITIONS = "terraspec.conditions"
KEY_FRICTION_PRIOR = "terraspec.friction_prior"
KEY_RESIDUAL_COV = "terraspec.residual_covariance"
KEY_NOVELTY = "terraspec.novelty"
KEY_EMBEDDING = "terraspec.embedding"
KEY_CALIBRATION = "terraspec.calibration"
METADATA_KEYS_V1 = (
    KEY_CONTRACT, KEY_WAVELENGTHS, KEY_CLASSES, KEY_PROTOTYPES,
    KEY_INPUT_HW, KEY_PRESET, KEY_METRICS, KEY_DATASET,
)
METADATA_KEYS_V2 = (
    *METADATA_KEYS_V1, KEY_CONTEXT_FIELDS, KEY_CONTEXT_REF, KEY_CONDITIONS, KEY_FRICTION_PRIOR,
    KEY_RESIDUAL_COV, KEY_NOVELTY,
)
METADATA_KEYS_V3 = (*METADATA_KEYS_V2, KEY_EMBEDDING, KEY_CALIBRATION)
METADATA_KEYS = METADATA_KEYS_V3
_KEYS_OF_VERSION = {"1": METADATA_KEYS_V1, "2": METADATA_KEYS_V2, "3": METADATA_KEYS_V3}
#: Keys `terraspec.embedding` must hold (v3): its width D, and the per-dimension mean [D]
#: and scale [D] > 0 of the output on the training split.
EMBEDDING_KEYS = ("width", "source", "mean", "scale")
#: Keys `terraspec.calibration` must hold (v3): the method and the temperatures the
#: shipped class and condition logits are already divided by.
CALIBRATION_KEYS = ("method", "class_temperature", "condition_temperature")
#: Keys `terraspec.novelty` must hold (docs/model-contract.md says how to compute the score).
NOVELTY_KEYS = ("kind", "input", "mean", "components", "variances", "residual_variance", "quantiles")
_STRING_KEYS = (KEY_CONTRACT, KEY_PRESET)


@dataclass(frozen=True)
class ModelInfo:
    """What a model declares about itself (parsed metadata_props); v1 models leave the
    v2 fields empty."""

    wavelengths_nm: list[float]
    classes: list[str]
    class_prototypes: list[list[float]]
    input_hw: tuple[int, int]
    preset: str
    metrics: Json
    dataset: Json
    version: str = CONTRACT_VERSION
    context_fields: list[str] = field(default_factory=list)
    context_reference_exposure: float = 0.0
    conditions: list[str] = field(default_factory=list)
    friction_prior: list[list[float]] = field(default_factory=list)
    residual_covariance: list[list[float]] = field(default_factory=list)
    novelty: Json = field(default_factory=dict)
    embedding: Json = field(default_factory=dict)
    calibration: Json = field(default_factory=dict)


class ContractError(ValueError):
    """A model violates the contract; the message names the broken rule."""


def metadata_props(info: ModelInfo) -> dict[str, str]:
    """Serialize `info` to the contract's metadata_props (all values are strings); v1
    keys only when `info.version` is "1"."""
    props = {
        KEY_CONTRACT: info.version,
        KEY_WAVELENGTHS: json.dumps([float(w) for w in info.wavelengths_nm]),
        KEY_CLASSES: json.dumps(list(info.classes)),
        KEY_PROTOTYPES: json.dumps([[round(float(v), 6) for v in row] for row in info.class_prototypes]),
        KEY_INPUT_HW: json.dumps(list(info.input_hw)),
        KEY_PRESET: info.preset,
        KEY_METRICS: json.dumps(info.metrics, sort_keys=True),
        KEY_DATASET: json.dumps(info.dataset, sort_keys=True),
    }
    if info.version == "1":
        return props
    props.update({
        KEY_CONTEXT_FIELDS: json.dumps(list(info.context_fields)),
        KEY_CONTEXT_REF: json.dumps(float(info.context_reference_exposure)),
        KEY_CONDITIONS: json.dumps(list(info.conditions)),
        KEY_FRICTION_PRIOR: json.dumps([[round(float(v), 6) for v in row] for row in info.friction_prior]),
        KEY_RESIDUAL_COV: json.dumps([[float(f"{v:.6g}") for v in row] for row in info.residual_covariance]),
        KEY_NOVELTY: json.dumps(info.novelty, sort_keys=True),
    })
    if info.version != "2":
        props[KEY_EMBEDDING] = json.dumps(info.embedding, sort_keys=True)
        props[KEY_CALIBRATION] = json.dumps(info.calibration, sort_keys=True)
    return props


def set_metadata(model: onnx.ModelProto, props: dict[str, str]) -> None:
    """Replace the model's metadata_props with `props`."""
    del model.metadata_props[:]
    for k, v in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v


def _dims(vi: onnx.ValueInfoProto) -> list[int | str]:
    return [d.dim_param if d.HasField("dim_param") else d.dim_value
            for d in vi.type.tensor_type.shape.dim]


def _is_matrix(v: object, rows: int, cols: int) -> bool:
    return (isinstance(v, list) and len(v) == rows
            and all(isinstance(r, list) and len(r) == cols and all(_finite(x) for x in r) for r in v))


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _names(v: object, what: str, lo: int, hi: int) -> list[str]:
    if not isinstance(v, list) or not all(isinstance(s, str) and s for s in v):
        raise ContractError(f"{what} must be a JSON list of names")
    if not lo <= len(v) <= hi:
        raise ContractError(f"{len(v)} {what}, expected {lo}..{hi}")
    if len(set(v)) != len(v):
        raise ContractError(f"{what} has duplicate names: {v}")
    return list(v)


def _parse_metadata(model: onnx.ModelProto) -> ModelInfo:
    props = {p.key: p.value for p in model.metadata_props}
    if KEY_CONTRACT not in props:
        raise ContractError(f"missing metadata_props: ['{KEY_CONTRACT}']")
    version = props[KEY_CONTRACT]
    if version not in SUPPORTED_VERSIONS:
        raise ContractError(f"{KEY_CONTRACT} is {version!r}, expected one of {list(SUPPORTED_VERSIONS)}")
    keys = _KEYS_OF_VERSION[version]
    missing = [k for k in keys if k not in props]
    if missing:
        raise ContractError(f"missing metadata_props: {missing}")
    try:
        parsed = {k: json.loads(props[k]) for k in keys if k not in _STRING_KEYS}
    except json.JSONDecodeError as e:
        raise ContractError(f"metadata is not valid JSON: {e}") from e
    hw = parsed[KEY_INPUT_HW]
    base = {"wavelengths_nm": parsed[KEY_WAVELENGTHS], "classes": parsed[KEY_CLASSES],
            "class_prototypes": parsed[KEY_PROTOTYPES], "input_hw": (int(hw[0]), int(hw[1])),
            "preset": props[KEY_PRESET], "metrics": parsed[KEY_METRICS], "dataset": parsed[KEY_DATASET]}
    if version == "1":
        return ModelInfo(**base, version="1")
    fields = _names(parsed[KEY_CONTEXT_FIELDS], KEY_CONTEXT_FIELDS, 1, MAX_CONTEXT)
    unknown = [f for f in fields if f not in KNOWN_FIELDS]
    if unknown:
        raise ContractError(f"{KEY_CONTEXT_FIELDS} has unknown fields {unknown}; known: {list(KNOWN_FIELDS)}")
    ref = parsed[KEY_CONTEXT_REF]
    if not _finite(ref) or ref <= 0:
        raise ContractError(f"{KEY_CONTEXT_REF} must be a positive number, not {props[KEY_CONTEXT_REF]!r}")
    conds = _names(parsed[KEY_CONDITIONS], KEY_CONDITIONS, 1, MAX_CONDITIONS)
    nov = parsed[KEY_NOVELTY]
    if not isinstance(nov, dict):
        raise ContractError(f"{KEY_NOVELTY} must be a JSON object")
    v3: Json = {}
    for key in (KEY_EMBEDDING, KEY_CALIBRATION):
        if version == "3":
            if not isinstance(parsed[key], dict):
                raise ContractError(f"{key} must be a JSON object")
            v3[key] = parsed[key]
    return ModelInfo(**base, version=version, context_fields=fields, context_reference_exposure=float(ref),
                     conditions=conds, friction_prior=parsed[KEY_FRICTION_PRIOR],
                     residual_covariance=parsed[KEY_RESIDUAL_COV], novelty=nov,
                     embedding=v3.get(KEY_EMBEDDING, {}), calibration=v3.get(KEY_CALIBRATION, {}))


def _check_v3_metadata(info: ModelInfo, outputs: dict[str, onnx.ValueInfoProto]) -> None:
    emb, cal = info.embedding, info.calibration
    missing = [f"{KEY_EMBEDDING}.{k}" for k in EMBEDDING_KEYS if k not in emb]
    missing += [f"{KEY_CALIBRATION}.{k}" for k in CALIBRATION_KEYS if k not in cal]
    if missing:
        raise ContractError(f"metadata lacks {missing}")
    d = emb["width"]
    if not isinstance(d, int) or isinstance(d, bool) or not 1 <= d <= MAX_EMBEDDING:
        raise ContractError(f"{KEY_EMBEDDING}.width is {d!r}, expected 1..{MAX_EMBEDDING}")
    for k in ("mean", "scale"):
        v = emb[k]
        if not (isinstance(v, list) and len(v) == d and all(_finite(x) for x in v)) or (
                k == "scale" and any(x <= 0 for x in v)):
            raise ContractError(f"{KEY_EMBEDDING}.{k} must be {d} finite numbers" + (" > 0" if k == "scale" else ""))
    if EMBEDDING_NAME not in outputs:
        raise ContractError(f"output {EMBEDDING_NAME} is missing: contract 3 requires it")
    dims = _dims(outputs[EMBEDDING_NAME])
    if dims[1:] != [d]:
        raise ContractError(f"output {EMBEDDING_NAME} dims {dims}, expected [N, {d}] ({KEY_EMBEDDING}.width)")
    for k in ("class_temperature", "condition_temperature"):
        if not _finite(cal[k]) or cal[k] <= 0:
            raise ContractError(f"{KEY_CALIBRATION}.{k} must be a positive number, not {cal[k]!r}")


def _check_v2_metadata(info: ModelInfo) -> None:
    b, c, m = len(info.wavelengths_nm), len(info.classes), len(info.conditions)
    if not _is_matrix(info.friction_prior, c, m):
        raise ContractError(f"{KEY_FRICTION_PRIOR} must be {c}x{m} numbers (classes x conditions)")
    cov = info.residual_covariance
    if not _is_matrix(cov, b, b):
        raise ContractError(f"{KEY_RESIDUAL_COV} must be {b}x{b} numbers")
    scale = max(abs(cov[i][i]) for i in range(b)) or 1.0
    if any(cov[i][i] < 0 for i in range(b)) or any(
            abs(cov[i][j] - cov[j][i]) > SYMMETRY_TOL * scale for i in range(b) for j in range(i)):
        raise ContractError(f"{KEY_RESIDUAL_COV} must be symmetric with a non-negative diagonal")
    # The daemon whitens spectral innovations with it (after adding COV_RIDGE of the mean
    # diagonal), so it must be a covariance: no eigenvalue below minus that ridge.
    mean_diag = sum(cov[i][i] for i in range(b)) / b
    if mean_diag <= 0 or float(np.linalg.eigvalsh(np.asarray(cov, dtype=np.float64)).min()) < -COV_RIDGE * mean_diag:
        raise ContractError(f"{KEY_RESIDUAL_COV} must be positive semi-definite with a positive diagonal")
    nov = info.novelty
    missing = [k for k in NOVELTY_KEYS if k not in nov]
    if missing:
        raise ContractError(f"{KEY_NOVELTY} lacks {missing}")
    comp, var, q = nov["components"], nov["variances"], nov["quantiles"]
    k = len(var) if isinstance(var, list) else -1
    ok = (nov["kind"] == "pca_mahalanobis" and nov["input"] == "spectrum"
          and isinstance(nov["mean"], list) and len(nov["mean"]) == b and all(_finite(v) for v in nov["mean"])
          and k >= 1 and all(_finite(v) and v > 0 for v in var) and _is_matrix(comp, k, b)
          and _finite(nov["residual_variance"]) and nov["residual_variance"] > 0
          and isinstance(q, dict) and isinstance(q.get("p"), list) and isinstance(q.get("d"), list)
          and len(q["p"]) == len(q["d"]) >= 2 and all(_finite(v) for v in q["p"] + q["d"])
          and all(x <= y for x, y in pairwise(q["p"])) and all(x <= y for x, y in pairwise(q["d"])))
    if not ok:
        raise ContractError(f"{KEY_NOVELTY} is malformed: kind pca_mahalanobis on the spectrum, mean [B], "
                            "components [k][B], variances [k] > 0, residual_variance > 0, quantiles "
                            "{p, d} ascending and of equal length")


def _row_dims(spec: TensorSpec, info: ModelInfo) -> list[int] | None:
    """The dims of one row of `spec` for a model declaring `info`; None for "[D]"."""
    h, w = info.input_hw
    return {"[H, W, 3]": [h, w, 3], "[K]": [len(info.context_fields)], "[B]": [len(info.wavelengths_nm)],
            "[C]": [len(info.classes)], "[M]": [len(info.conditions)], "[2]": [2]}.get(spec.row)


def _check_tensor(side: str, spec: TensorSpec, vi: onnx.ValueInfoProto, info: ModelInfo) -> None:
    if vi.type.tensor_type.elem_type != _ELEMENTS[spec.element]:
        raise ContractError(f"{side} {spec.name} must be {spec.element}")
    d = _dims(vi)
    want = _row_dims(spec, info)
    row = ", ".join(str(x) for x in want) if want is not None else "D"
    # The daemon sets an input's batch size, so it must be symbolic; an output's may be inferred.
    batch_ok = side == "output" or isinstance(d[0] if d else None, str)
    fixed = all(isinstance(x, int) and x > 0 for x in d[1:])
    if len(d) != 1 + (len(want) if want is not None else 1) or not batch_ok or not fixed or (
            want is not None and d[1:] != want):
        extra = f" ({KEY_CONTEXT_FIELDS} has {want[0]} fields)" if spec.row == "[K]" and want else ""
        raise ContractError(f"{side} {spec.name} dims {d}, expected [N, {row}]{extra}")


def _check_side(side: str, found: dict[str, onnx.ValueInfoProto], table: tuple[TensorSpec, ...],
                info: ModelInfo) -> None:
    for spec in tensor_specs(table, info.version):
        if spec.name in found:
            _check_tensor(side, spec, found[spec.name], info)
        elif spec.required_in(info.version):
            raise ContractError(f"{side} {spec.name} is missing: contract {info.version} requires it "
                                f"(the model's {side}s: {sorted(found)})")


def _check_io(model: onnx.ModelProto, info: ModelInfo) -> None:
    g = model.graph
    inits = {i.name for i in g.initializer}
    inputs = {i.name: i for i in g.input if i.name not in inits}
    _check_side("input", inputs, INPUTS, info)
    known = [s.name for s in tensor_specs(INPUTS, info.version)]
    unknown = sorted(set(inputs) - set(known))
    if unknown:
        raise ContractError(f"input {unknown[0]} is not in contract {info.version}, so the daemon cannot feed it "
                            f"(its inputs: {known})")
    # An output the contract does not know is allowed: the daemon ignores it.
    _check_side("output", {o.name: o for o in g.output}, OUTPUTS, info)


def validate(model: onnx.ModelProto) -> ModelInfo:
    """Check a loaded model against contract v3 (or v2, v1, by its `terraspec.contract`) and
    return its parsed metadata. Raises ContractError naming the first rule that fails."""
    opset = max((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), default=0)
    if opset < MIN_OPSET:
        raise ContractError(f"opset {opset} < {MIN_OPSET}")
    info = _parse_metadata(model)
    b, c = len(info.wavelengths_nm), len(info.classes)
    if not 1 <= c <= MAX_CLASSES:
        raise ContractError(f"{c} classes, expected 1..{MAX_CLASSES}")
    if len(info.class_prototypes) != c or any(len(r) != b for r in info.class_prototypes):
        raise ContractError(f"class_prototypes must be {c}x{b}")
    if info.version != "1":
        _check_v2_metadata(info)
    _check_io(model, info)
    if info.version == "3":
        _check_v3_metadata(info, {o.name: o for o in model.graph.output})
    return info


def validate_file(path: Path) -> ModelInfo:
    """Load an ONNX file and validate it (see `validate`)."""
    try:
        model = onnx.load(str(path))
    except Exception as e:  # onnx raises DecodeError and others for corrupt files
        raise ContractError(f"{path}: not a readable ONNX model: {e}") from e
    return validate(model)
