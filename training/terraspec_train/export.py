"""ONNX export per model contract v1, with an ONNX Runtime vs PyTorch check."""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import nn

from terraspec_train import contract
from terraspec_train.model import RSNet

OPSET = 17
#: Largest allowed |ORT - PyTorch| per output element (fp32, different kernels).
ATOL = 1e-4
N_DIM = "N"


class ContractWrapper(nn.Module):
    """uint8 [N, H, W, 3] RGB in, contract outputs out; scaling happens in the graph."""

    def __init__(self, model: RSNet) -> None:
        super().__init__()
        self.model = model

    def forward(self, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Run RS-Net on uint8 NHWC RGB."""
        x = rgb.permute(0, 3, 1, 2).to(torch.float32) * (1.0 / 255.0)
        return self.model(x)


def to_onnx(model: RSNet) -> onnx.ModelProto:
    """Trace `model` (eval mode) to an ONNX model with a dynamic batch dimension."""
    model = model.eval()
    h, w = model.preset.input_hw
    dummy = torch.zeros(2, h, w, 3, dtype=torch.uint8)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            ContractWrapper(model), (dummy,), buf, dynamo=False, opset_version=OPSET,
            input_names=[contract.INPUT_NAME], output_names=list(contract.OUTPUT_NAMES),
            dynamic_axes={n: {0: N_DIM} for n in (contract.INPUT_NAME, *contract.OUTPUT_NAMES)},
        )
    return onnx.load_from_string(buf.getvalue())


def max_abs_diff(model: RSNet, onnx_bytes: bytes, rgb: np.ndarray) -> float:
    """Largest |ORT - PyTorch| over all outputs for uint8 NHWC `rgb`."""
    sess = ort.InferenceSession(onnx_bytes, providers=["CPUExecutionProvider"])
    got = sess.run(list(contract.OUTPUT_NAMES), {contract.INPUT_NAME: rgb})
    with torch.no_grad():
        want = ContractWrapper(model.eval())(torch.from_numpy(rgb))
    return max(float(np.abs(g - w.numpy()).max()) for g, w in zip(got, want))


def export_model(model: RSNet, info: contract.ModelInfo, path: Path, seed: int = 0) -> float:
    """Export `model` with contract metadata to `path`, validate it, and check ORT.

    Returns the measured max |ORT - PyTorch| on random uint8 input; raises if it
    exceeds ATOL or the file breaks the contract.
    """
    proto = to_onnx(model)
    contract.set_metadata(proto, contract.metadata_props(info))
    onnx.checker.check_model(proto)
    contract.validate(proto)
    data = proto.SerializeToString()
    h, w = model.preset.input_hw
    rgb = np.random.default_rng(seed).integers(0, 256, (4, h, w, 3), dtype=np.uint8)
    diff = max_abs_diff(model, data, rgb)
    if diff > ATOL:
        raise RuntimeError(f"ONNX Runtime differs from PyTorch by {diff:.3g} > {ATOL}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return diff


def export_checkpoint(checkpoint: Path, data_root: Path, metrics_json: Path | None, out: Path) -> float:
    """Export a `fit` checkpoint with metadata from the dataset manifest and evaluate's JSON.

    `metrics_json` is evaluate's metrics.json (its headline figures become
    `terraspec.metrics`); None writes `{}`. Returns the ORT-vs-PyTorch max difference.
    """
    from terraspec_train.data.manifest import dataset_info, read_manifest
    from terraspec_train.train import load_checkpoint

    model, _ = load_checkpoint(checkpoint)
    man = read_manifest(data_root)
    figures = json.loads(metrics_json.read_text())["headline"] if metrics_json else {}
    info = contract.ModelInfo(
        wavelengths_nm=man["wavelengths_nm"], classes=man["classes"],
        class_prototypes=man["class_prototypes"], input_hw=model.preset.input_hw,
        preset=model.preset.name, metrics=figures, dataset=dataset_info(man))
    diff = export_model(model, info, out)
    size_mb = out.stat().st_size / 1e6
    print(f"export: {checkpoint} -> {out} ({size_mb:.1f} MB, opset {OPSET}), "
          f"max |ORT - PyTorch| = {diff:.2e} (tolerance {ATOL:g})")
    return diff
