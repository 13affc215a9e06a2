"""Batch prediction from an ONNX model (ONNX Runtime) or a training checkpoint (PyTorch)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import onnxruntime as ort
import torch
from tqdm import tqdm

from terraspec_train import contract
from terraspec_train.export import ContractWrapper

Outputs = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass
class Predictor:
    """A model behind the contract's interface: uint8 NHWC in, (spectrum, logits, friction) out.

    Attributes:
        run: maps a uint8 batch [N, H, W, 3] to the three outputs.
        kind: "onnx" or "checkpoint".
        dataset: the `terraspec.dataset` object (ONNX) or {} (checkpoint).
    """

    run: Callable[[np.ndarray], Outputs]
    kind: str
    dataset: dict


def load_predictor(path: Path, threads: int = 2) -> Predictor:
    """Open a `.onnx` model or a `.pt` checkpoint from `fit`."""
    if path.suffix == ".onnx":
        info = contract.validate_file(path)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])

        def run_onnx(rgb: np.ndarray) -> Outputs:
            s, c, f = sess.run(list(contract.OUTPUT_NAMES), {contract.INPUT_NAME: rgb})
            return s, c, f

        return Predictor(run_onnx, "onnx", info.dataset)
    from terraspec_train.train import load_checkpoint

    torch.set_num_threads(threads)
    model, _ = load_checkpoint(path)
    wrapped = ContractWrapper(model).eval()

    def run_torch(rgb: np.ndarray) -> Outputs:
        with torch.no_grad():
            s, c, f = wrapped(torch.from_numpy(rgb))
        return s.numpy(), c.numpy(), f.numpy()

    return Predictor(run_torch, "checkpoint", {})


def predict_all(pred: Predictor, rgb: np.ndarray, batch: int = 128, desc: str = "predict") -> Outputs:
    """Run `pred` over all of `rgb` in batches, with a progress bar."""
    parts = [pred.run(np.ascontiguousarray(rgb[i:i + batch]))
             for i in tqdm(range(0, len(rgb), batch), desc=desc, unit="batch", leave=False)]
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))  # type: ignore[return-value]
