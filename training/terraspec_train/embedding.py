"""`add-embedding`: give an exported contract-2 RS-Net ONNX file the optional `embedding`
(contract 3 models are exported with theirs, export.fit_embedding).

The embedding is the trunk's pooled features: the mean over the patch of the fused
transition-1 and last-layer feature maps ([N, 160] for the `cell` preset), the same vector
the friction residual head and the material classifier read. The graph already computes it
(a `ReduceMean` over H and W of the trunk's output); this adds it as a graph output under
the contract's name, so a model exported before the embedding existed (model v2) serves
the map's online friction learner without retraining. Every other output is unchanged:
the function checks that on a random batch with ONNX Runtime.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import helper

from terraspec_train import contract

#: The contract's name of the output.
EMBEDDING = contract.EMBEDDING_NAME
#: Metadata key describing where the embedding comes from (informational in contract 2).
EMBEDDING_KEY = contract.KEY_EMBEDDING


def _pooled_trunk_output(proto: onnx.ModelProto) -> str:
    """The name of the tensor holding the trunk's pooled features: the one ReduceMean over
    axes (2, 3), without kept dimensions, of the trunk's output."""
    found: list[str] = []
    for node in proto.graph.node:
        if node.op_type != "ReduceMean" or not node.input[0].startswith("/model/trunk/"):
            continue
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        if list(attrs.get("axes", [])) == [2, 3] and attrs.get("keepdims", 1) == 0:
            found.append(str(node.output[0]))
    if len(found) != 1:
        raise ValueError(f"expected one pooled trunk output (ReduceMean over H, W of the trunk), found {found}")
    return found[0]


def _width(proto: onnx.ModelProto, tensor: str) -> int:
    """The fixed second dimension of `tensor`, by ONNX shape inference."""
    inferred = onnx.shape_inference.infer_shapes(proto)
    for vi in inferred.graph.value_info:
        if vi.name == tensor:
            dims = vi.type.tensor_type.shape.dim
            if len(dims) == 2 and dims[1].HasField("dim_value"):
                return int(dims[1].dim_value)
    raise ValueError(f"the width of {tensor} cannot be inferred")


def with_embedding(proto: onnx.ModelProto) -> tuple[onnx.ModelProto, int]:
    """A copy of `proto` with the pooled trunk features as output `embedding` [N, D], and
    D. Raises ValueError when it has one already or the pooled features cannot be found."""
    if any(o.name == EMBEDDING for o in proto.graph.output):
        raise ValueError(f"the model already has an output named {EMBEDDING}")
    out = onnx.ModelProto()
    out.CopyFrom(proto)
    source = _pooled_trunk_output(out)
    width = _width(out, source)
    batch = out.graph.output[0].type.tensor_type.shape.dim[0].dim_param or "N"
    out.graph.node.append(helper.make_node("Identity", [source], [EMBEDDING], name="/embedding/Identity"))
    out.graph.output.append(helper.make_tensor_value_info(EMBEDDING, onnx.TensorProto.FLOAT, [batch, width]))
    described = {"source": "mean over the patch of the trunk's fused features", "tensor": source, "width": width}
    props = {p.key: p.value for p in out.metadata_props}
    contract.set_metadata(out, {**props, EMBEDDING_KEY: json.dumps(described)})
    onnx.checker.check_model(out)
    contract.validate(out)
    return out, width


def _same_outputs(before: onnx.ModelProto, after: onnx.ModelProto, seed: int = 0) -> float:
    """Largest difference of the outputs `before` has between the two graphs, on a random
    batch (uint8 RGB, and a zero context where the graph takes one)."""
    rng = np.random.default_rng(seed)
    feeds: dict[str, np.ndarray] = {}
    for i in before.graph.input:
        dims = [d.dim_value if d.HasField("dim_value") else 3 for d in i.type.tensor_type.shape.dim]
        if i.type.tensor_type.elem_type == onnx.TensorProto.UINT8:
            feeds[i.name] = rng.integers(0, 256, dims, dtype=np.uint8)
        else:
            feeds[i.name] = np.zeros(dims, dtype=np.float32)
    names = [o.name for o in before.graph.output]
    old = ort.InferenceSession(before.SerializeToString(), providers=["CPUExecutionProvider"]).run(names, feeds)
    new = ort.InferenceSession(after.SerializeToString(), providers=["CPUExecutionProvider"]).run(names, feeds)
    return max(float(np.abs(a - b).max()) for a, b in zip(old, new, strict=True))


def add_embedding(src: Path, dst: Path) -> int:
    """Writes `src` with an `embedding` output to `dst` (which may be `src`); returns its
    width. Raises RuntimeError when any other output changed."""
    proto = onnx.load(src)
    out, width = with_embedding(proto)
    diff = _same_outputs(proto, out)
    if diff != 0.0:
        raise RuntimeError(f"adding the embedding changed the model's outputs by {diff:.3g}")
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(out.SerializeToString())
    return width
