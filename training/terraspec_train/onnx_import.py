"""`import-onnx`: turn an exported RS-Net ONNX file back into a `fit` checkpoint.

The shipped v1 model exists only as ONNX. The exporter folded each BatchNorm that follows
a convolution (the stem's conv0 -> norm0 and every dense layer's conv1 -> norm2) into the
convolution (weight W' = W * gamma / sigma, bias b' = beta - mu * gamma / sigma), so those
BatchNorms' own tensors are gone. They are rebuilt so that the network computes exactly
the same function in eval mode *and* normalises the same way in train mode: conv weight =
W', and the BatchNorm gets running mean m and variance v measured of W'x on real patches,
weight sqrt(v + eps) and bias b' + m (then BN(W'x) = W'x + b' with running statistics,
and about that with batch statistics). Every other tensor keeps its name.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import nn

from terraspec_train import contract
from terraspec_train.model import RSNet

_FUSED = re.compile(r"^/model/trunk/(?:(conv0)|(denseblock\d+)/(denselayer\d+)/conv1)/Conv$")


def _fused_pairs(proto: onnx.ModelProto) -> dict[str, tuple[str, np.ndarray, np.ndarray]]:
    """conv module name -> (its BatchNorm's module name, W', b') for each folded pair."""
    inits = {i.name: numpy_helper.to_array(i) for i in proto.graph.initializer}
    out = {}
    for node in proto.graph.node:
        m = _FUSED.match(node.name)
        if node.op_type != "Conv" or not m or len(node.input) < 3:
            continue
        if m.group(1):
            conv, bn = "trunk.features.conv0", "trunk.features.norm0"
        else:
            base = f"trunk.features.{m.group(2)}.{m.group(3)}"
            conv, bn = f"{base}.conv1", f"{base}.norm2"
        out[conv] = (bn, inits[node.input[1]], inits[node.input[2]])
    return out


def import_onnx(model: RSNet, onnx_path: Path, rgb: np.ndarray, batch: int = 128) -> tuple[int, list[str]]:
    """Load `onnx_path`'s tensors into `model` (matching name and shape); rebuild folded
    BatchNorms from patches `rgb` (uint8 NHWC); take the context's reference exposure from
    its metadata (v2 and later). Returns (tensors loaded, model tensors left)."""
    proto = onnx.load(str(onnx_path))
    props = {p.key: p.value for p in proto.metadata_props}
    if contract.KEY_CONTEXT_REF in props:
        model.context_reference = float(json.loads(props[contract.KEY_CONTEXT_REF]))
    named = {i.name.removeprefix("model."): torch.from_numpy(numpy_helper.to_array(i).copy())
             for i in proto.graph.initializer if i.name.startswith("model.")}
    pairs = _fused_pairs(proto)
    ours = model.state_dict()
    picked = {k: v for k, v in named.items() if k in ours and ours[k].shape == v.shape}
    for conv, (bn, w, b) in pairs.items():
        picked[f"{conv}.weight"] = torch.from_numpy(w.copy())
        picked[f"{bn}.weight"] = torch.ones(len(b))
        picked[f"{bn}.bias"] = torch.from_numpy(b.copy())
        picked[f"{bn}.running_mean"] = torch.zeros(len(b))
        picked[f"{bn}.running_var"] = torch.ones(len(b))
    model.load_state_dict(picked, strict=False)
    modules = dict(model.named_modules())
    # Identity BatchNorms: var + eps must be 1.
    for bn, _, _ in pairs.values():
        norm = modules[bn]
        assert isinstance(norm, nn.BatchNorm2d) and norm.running_var is not None
        norm.running_var.fill_(1.0 - norm.eps)
    sums: dict[str, list[torch.Tensor]] = {c: [] for c in pairs}

    def hook(name: str) -> Callable[[nn.Module, tuple[torch.Tensor, ...], torch.Tensor], None]:
        def f(_m: nn.Module, _i: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
            sums[name].append(torch.stack([out.mean((0, 2, 3)), (out**2).mean((0, 2, 3))]) * len(out))
        return f

    handles = [modules[c].register_forward_hook(hook(c)) for c in pairs]
    model.eval()
    n = len(rgb)
    ctx = torch.zeros(min(batch, n), model.n_context)
    with torch.no_grad():
        for i in range(0, n, batch):
            x = torch.from_numpy(rgb[i:i + batch]).permute(0, 3, 1, 2).float() / 255.0
            model(x, ctx[: len(x)])
    for h in handles:
        h.remove()
    with torch.no_grad():
        for conv, (bn, _, b) in pairs.items():
            s = torch.stack(sums[conv]).sum(0) / n
            m, v = s[0], (s[1] - s[0] ** 2).clamp(min=1e-8)
            norm = modules[bn]
            assert isinstance(norm, nn.BatchNorm2d)
            assert norm.running_mean is not None and norm.running_var is not None
            norm.running_mean.copy_(m)
            norm.running_var.copy_(v)
            norm.weight.copy_(torch.sqrt(v + norm.eps))
            norm.bias.copy_(torch.from_numpy(b.copy()) + m)
    loaded = set(picked)
    return len(loaded), sorted(k for k in ours if k not in loaded)
