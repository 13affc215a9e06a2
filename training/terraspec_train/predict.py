"""Batch prediction from an ONNX model (ONNX Runtime) or a training checkpoint (PyTorch).

Outputs are (spectrum, class_logits, friction, condition_logits): the order keeps the v1
indices of the first three; a contract-v1 model has no condition output, its
condition_logits are [N, 0].
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from tqdm import tqdm

from terraspec_train import contract
from terraspec_train.aliases import Json
from terraspec_train.context import CONTEXT_FIELDS, context_arrays
from terraspec_train.export import ContractWrapper

Outputs = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass
class Predictor:
    """A model behind the contract's interface: uint8 NHWC (+ context) in, outputs out.

    Attributes:
        run: maps a uint8 batch [N, H, W, 3] and a context [N, K] (None for v1) to Outputs.
        kind: "onnx" or "checkpoint".
        dataset: the `terraspec.dataset` object (ONNX) or {} (checkpoint).
        version: contract version ("1", "2" or "3"; a checkpoint reports "2").
        context_fields: the context columns (empty for v1).
        reference: R of log2_exposure_rel.
        conditions: condition names (empty for v1).
    """

    run: Callable[[np.ndarray, np.ndarray | None], Outputs]
    kind: str
    dataset: Json
    version: str = contract.CONTRACT_VERSION
    context_fields: list[str] = field(default_factory=list)
    reference: float = 1.0
    conditions: list[str] = field(default_factory=list)

    def context(self, arrays: dict[str, np.ndarray], valid: np.ndarray | bool = True) -> np.ndarray | None:
        """The model's context [N, K] for a split's camera metadata (None for v1)."""
        if not self.context_fields:
            return None
        if list(self.context_fields) != list(CONTEXT_FIELDS):
            raise ValueError(f"context fields {self.context_fields} are not {list(CONTEXT_FIELDS)}")
        return context_arrays(arrays, self.reference, valid)


def load_predictor(path: Path, threads: int = 2) -> Predictor:
    """Open a `.onnx` model (contract v1, v2 or v3) or a `.pt` checkpoint from `fit`."""
    if path.suffix == ".onnx":
        info = contract.validate_file(path)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        if info.version == "1":
            def run_v1(rgb: np.ndarray, ctx: np.ndarray | None) -> Outputs:
                s, c, f = sess.run(list(contract.OUTPUT_NAMES_V1), {contract.INPUT_NAME: rgb})
                return s, c, f, np.zeros((len(rgb), 0), np.float32)

            return Predictor(run_v1, "onnx", info.dataset, "1")

        def run_onnx(rgb: np.ndarray, ctx: np.ndarray | None) -> Outputs:
            if ctx is None:
                ctx = np.zeros((len(rgb), len(info.context_fields)), np.float32)
            s, c, m, f = sess.run(list(contract.OUTPUT_NAMES_V2),
                                  {contract.INPUT_NAME: rgb, contract.CONTEXT_NAME: ctx})
            return s, c, f, m

        return Predictor(run_onnx, "onnx", info.dataset, info.version, list(info.context_fields),
                         info.context_reference_exposure, list(info.conditions))
    from terraspec_train.train import load_checkpoint

    torch.set_num_threads(threads)
    model, _ = load_checkpoint(path)
    wrapped = ContractWrapper(model).eval()

    def run_torch(rgb: np.ndarray, ctx: np.ndarray | None) -> Outputs:
        if ctx is None:
            ctx = np.zeros((len(rgb), model.n_context), np.float32)
        with torch.no_grad():
            s, c, m, f = wrapped(torch.from_numpy(rgb), torch.from_numpy(ctx))
        return s.numpy(), c.numpy(), f.numpy(), m.numpy()

    return Predictor(run_torch, "checkpoint", {}, "2", list(CONTEXT_FIELDS), model.context_reference,
                     ["dry", "wet", "icy"][: model.n_conditions])


def predict_all(pred: Predictor, rgb: np.ndarray, ctx: np.ndarray | None = None, batch: int = 128,
                desc: str = "predict") -> Outputs:
    """Run `pred` over all of `rgb` (and `ctx`) in batches, with a progress bar."""
    parts = [pred.run(np.ascontiguousarray(rgb[i:i + batch]), None if ctx is None else ctx[i:i + batch])
             for i in tqdm(range(0, len(rgb), batch), desc=desc, unit="batch", leave=False)]
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(4))  # type: ignore[return-value]


@torch.no_grad()
def torch_outputs(model: torch.nn.Module, rgb: np.ndarray, ctx: np.ndarray, batch: int = 128
                  ) -> dict[str, np.ndarray]:
    """Every head's output of an RSNet (forward_all) on uint8 NHWC `rgb` and `ctx`."""
    model.eval()
    outs: dict[str, list[np.ndarray]] = {}
    for i in range(0, len(rgb), batch):
        x = torch.from_numpy(np.ascontiguousarray(rgb[i:i + batch])).permute(0, 3, 1, 2).float() / 255.0
        o = model.forward_all(x, torch.from_numpy(ctx[i:i + batch]))  # type: ignore[operator]
        for k, v in o.items():
            outs.setdefault(k, []).append(v.float().numpy())
    return {k: np.concatenate(v) for k, v in outs.items()}
