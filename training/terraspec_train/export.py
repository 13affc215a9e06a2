"""ONNX export per model contract v3 (v2 and v1 for fixtures), with an ONNX Runtime vs PyTorch check."""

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
from terraspec_train.aliases import Json
from terraspec_train.model import RSNet

OPSET = 17
#: Largest allowed |ORT - PyTorch| per output element (fp32, different kernels).
ATOL = 1e-4
N_DIM = "N"


class ContractWrapper(nn.Module):
    """uint8 [N, H, W, 3] RGB and float32 [N, K] context in, the contract's outputs `names`
    out (default v2's: spectrum, class_logits, condition_logits, friction; v3 adds the
    embedding); the pixel scaling happens in the graph."""

    def __init__(self, model: RSNet, names: tuple[str, ...] = contract.OUTPUT_NAMES_V2) -> None:
        super().__init__()
        self.model = model
        self.names = names

    def forward(self, rgb: torch.Tensor, context: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The outputs `names` of uint8 NHWC RGB, in that order."""
        x = rgb.permute(0, 3, 1, 2).to(torch.float32) * (1.0 / 255.0)
        out = self.model(x, context, all_outputs=True)
        assert isinstance(out, dict)
        return tuple(out[n] for n in self.names)


class ContractV1Wrapper(nn.Module):
    """Contract v1's interface on the same network: `rgb` only (context all 0, i.e. no
    metadata), outputs (spectrum, class_logits, friction). For fixtures and tests."""

    def __init__(self, model: RSNet) -> None:
        super().__init__()
        self.model = model

    def forward(self, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(spectrum, class_logits, friction) of uint8 NHWC RGB."""
        x = rgb.permute(0, 3, 1, 2).to(torch.float32) * (1.0 / 255.0)
        ctx = torch.zeros(x.shape[0], self.model.n_context, dtype=torch.float32) * x[:, :1, 0, 0]
        s, c, _, f = self.model(x, ctx)
        return s, c, f


def to_onnx(model: RSNet, version: str = contract.CONTRACT_VERSION) -> onnx.ModelProto:
    """Trace `model` (eval mode) to an ONNX model with a dynamic batch dimension."""
    model = model.eval()
    h, w = model.preset.input_hw
    dummy = torch.zeros(2, h, w, 3, dtype=torch.uint8)
    buf = io.BytesIO()
    if version == "1":
        wrapper: nn.Module = ContractV1Wrapper(model)
        args: tuple[torch.Tensor, ...] = (dummy,)
        ins, outs = [contract.INPUT_NAME], list(contract.OUTPUT_NAMES_V1)
    else:
        names = contract.OUTPUT_NAMES_V2 if version == "2" else contract.OUTPUT_NAMES
        wrapper = ContractWrapper(model, names)
        args = (dummy, torch.zeros(2, model.n_context))
        ins, outs = [contract.INPUT_NAME, contract.CONTEXT_NAME], list(names)
    wrapper.eval()  # export restores the wrapper's mode afterwards: keep the model in eval mode
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        # The TorchScript exporter (dynamo=False) writes to a file object too; torch annotates paths only.
        torch.onnx.export(wrapper, args, buf, dynamo=False,  # type: ignore[arg-type]
                          opset_version=OPSET, input_names=ins, output_names=outs,
                          dynamic_axes={n: {0: N_DIM} for n in (*ins, *outs)})
    return onnx.load_from_string(buf.getvalue())


def max_abs_diff(model: RSNet, onnx_bytes: bytes, rgb: np.ndarray, ctx: np.ndarray | None = None,
                 version: str = contract.CONTRACT_VERSION) -> float:
    """Largest |ORT - PyTorch| over all outputs for uint8 NHWC `rgb` (and `ctx`; None = v1)."""
    sess = ort.InferenceSession(onnx_bytes, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        if ctx is None:
            got = sess.run(list(contract.OUTPUT_NAMES_V1), {contract.INPUT_NAME: rgb})
            want = ContractV1Wrapper(model.eval())(torch.from_numpy(rgb))
        else:
            names = contract.OUTPUT_NAMES_V2 if version == "2" else contract.OUTPUT_NAMES
            got = sess.run(list(names), {contract.INPUT_NAME: rgb, contract.CONTEXT_NAME: ctx})
            want = ContractWrapper(model.eval(), names)(torch.from_numpy(rgb), torch.from_numpy(ctx))
    return max(float(np.abs(g - w.numpy()).max()) for g, w in zip(got, want, strict=True))


def check_inputs(model: RSNet, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The export check's batch: random uint8 RGB and a context whose first half has
    metadata (random fields, flag 1) and whose second half has none (all 0)."""
    rng = np.random.default_rng(seed)
    h, w = model.preset.input_hw
    rgb = rng.integers(0, 256, (4, h, w, 3), dtype=np.uint8)
    ctx = rng.normal(0.0, 1.0, (4, model.n_context)).astype(np.float32)
    ctx[:, -1] = 1.0
    ctx[2:] = 0.0
    return rgb, ctx


def export_model(model: RSNet, info: contract.ModelInfo, path: Path, seed: int = 0) -> float:
    """Export `model` with contract metadata to `path`, validate it, and check ORT against
    PyTorch on both inputs. Returns the max |ORT - PyTorch|; raises if it exceeds ATOL
    or the file breaks the contract. `info.version` "1" writes a v1 graph."""
    proto = to_onnx(model, info.version)
    contract.set_metadata(proto, contract.metadata_props(info))
    onnx.checker.check_model(proto)
    contract.validate(proto)
    data = proto.SerializeToString()
    rgb, ctx = check_inputs(model, seed)
    diff = max_abs_diff(model, data, rgb, None if info.version == "1" else ctx, info.version)
    if diff > ATOL:
        raise RuntimeError(f"ONNX Runtime differs from PyTorch by {diff:.3g} > {ATOL}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return diff


def validation_statistics(model: RSNet, data_root: Path, threads: int = 2, transfer_folds: Path | None = None
                          ) -> Json:
    """Calibrate the friction variance on the validation split (every fifth patch without
    metadata, as fit validates) and derive the residual covariance and novelty statistics.
    With `transfer_folds` (a leave-one-family-out directory), the temperatures are the
    validation split's times the transfer factors fitted on its folds (`transfer`).

    Sets `model.logvar_offset` and the class and condition temperatures in place; returns
    {"logvar_offset", "coverage_before", "coverage_after", "residual_covariance",
    "novelty", "calibration"}.
    """
    from terraspec_train import calibrate
    from terraspec_train.context import context_arrays, fixed_drop_mask
    from terraspec_train.data.generate import load_split
    from terraspec_train.predict import torch_outputs

    torch.set_num_threads(threads)
    val = load_split(data_root, "val")
    ctx = context_arrays(val, model.context_reference, fixed_drop_mask(len(val["label"])))
    o = torch_outputs(model, val["rgb"], ctx)
    fr, true = o["friction"], val["friction"]
    ok = np.isfinite(true)
    before = float(np.mean(np.abs(true[ok] - fr[ok, 0]) <= 2 * np.exp(0.5 * fr[ok, 1])))
    off = calibrate.logvar_offset(fr[:, 0], fr[:, 1], true)
    with torch.no_grad():
        model.logvar_offset += off
    lv = np.clip(fr[:, 1] + off, -10.0, 2.0)
    after = float(np.mean(np.abs(true[ok] - fr[ok, 0]) <= 2 * np.exp(0.5 * lv[ok])))
    temps = calibrate.round_json(calibrate.calibrate_temperatures(model, o, val))
    assert isinstance(temps, dict)
    calibration = {"method": "temperature", "fitted_on": "validation split (the training families; every fifth "
                   "patch without metadata)", **temps}
    if transfer_folds is not None:
        calibration = with_transfer(model, calibration, transfer_folds, data_root, val, threads)
    return {"logvar_offset": float(model.logvar_offset), "coverage_before": before, "coverage_after": after,
            "residual_covariance": calibrate.residual_covariance(o["spectrum"], val["spectrum"]).tolist(),
            "novelty": calibrate.round_json(calibrate.novelty_stats(o["spectrum"])),  # JSON object
            "calibration": calibration}


def with_transfer(model: RSNet, calibration: Json, folds_dir: Path, data_root: Path, val: dict[str, np.ndarray],
                  threads: int) -> Json:
    """Multiply `model`'s temperatures by the transfer factors of the folds in `folds_dir`
    (one per training family) for the heads its `transfer.json` keeps, and return
    `calibration` saying so."""
    from terraspec_train import transfer
    from terraspec_train.data.manifest import read_manifest

    decision = transfer.read_decision(folds_dir)
    families = list(read_manifest(data_root)["training_families"])
    fitted = transfer.factors(transfer.from_fold_dir(folds_dir, families, val, threads))
    found = transfer.restrict(fitted, decision)
    out = dict(calibration, validation_temperatures={h: calibration[f"{h}_temperature"] for h in transfer.HEADS})
    for head in transfer.HEADS:
        buffer = getattr(model, f"{head}_temperature")
        with torch.no_grad():
            buffer.mul_(found[head])
        out[f"{head}_temperature"] = round(float(buffer), 7)
    out["transfer"] = {"class_factor": round(found["class"], 7), "condition_factor": round(found["condition"], 7),
                       "fitted": {h: round(fitted[h], 7) for h in transfer.HEADS},
                       "kept": {h: decision[h]["kept"] for h in transfer.HEADS},
                       "folds": str(folds_dir), "families": fitted["folds"],
                       "fitted_on": "each leave-one-family-out fold's validation patches of the family it left out "
                                    "(an unseen camera; no test patch)",
                       "kept_where": "the nested factors lowered the folds' held-out NLL and Brier score on average "
                                     "(evaluate --lofo, transfer.json)"}
    return out


#: Training patches the embedding's principal directions are computed from.
EMBEDDING_SAMPLE = 6000


def fit_embedding(model: RSNet, data_root: Path, threads: int = 2, seed: int = 0) -> Json:
    """Set the embedding projection to the EMBEDDING_DIM principal directions of the pooled
    trunk features of EMBEDDING_SAMPLE training patches (every family, the camera-
    randomised ones included) and return `terraspec.embedding`: its width, what it is, the
    per-dimension mean and scale of the output on those patches and the share of the
    features' variance it keeps."""
    from terraspec_train.context import context_arrays
    from terraspec_train.data.generate import load_split
    from terraspec_train.predict import torch_outputs

    torch.set_num_threads(threads)
    train = load_split(data_root, "train")
    pick = np.sort(np.random.default_rng(seed).permutation(len(train["label"]))[:EMBEDDING_SAMPLE])
    rgb = train["rgb"][pick]
    ctx = context_arrays({k: v[pick] for k, v in train.items()}, model.context_reference)
    feats = torch_outputs(_PooledTap(model), rgb, ctx)["pooled"].astype(np.float64)
    d = model.embedding_projection.shape[0]
    if len(feats) < d:
        raise ValueError(f"the embedding's {d} directions need at least {d} training patches, the split has "
                         f"{len(feats)}")
    mean = feats.mean(axis=0)
    _, sv, vt = np.linalg.svd(feats - mean, full_matrices=False)
    with torch.no_grad():
        model.embedding_mean.copy_(torch.from_numpy(mean).float())
        model.embedding_projection.copy_(torch.from_numpy(vt[:d]).float())
    out = (feats - mean) @ vt[:d].T
    return {"width": d, "source": f"the pooled trunk features (mean over the patch of the fused transition-1 and "
            f"last-layer maps, {feats.shape[1]} wide), centred and projected on their {d} principal directions "
            f"on {len(pick)} training patches: Euclidean distances are appearance distances",
            "mean": [round(float(v), 6) for v in out.mean(axis=0)],
            "scale": [round(float(v), 6) for v in out.std(axis=0)],
            "variance_kept": round(float((sv[:d] ** 2).sum() / (sv**2).sum()), 6)}


class _PooledTap(nn.Module):
    """forward_all's interface with the pooled trunk features as its only output."""

    def __init__(self, model: RSNet) -> None:
        super().__init__()
        self.model = model

    def forward_all(self, x: torch.Tensor, ctx: torch.Tensor) -> dict[str, torch.Tensor]:
        """{"pooled": [N, 160]} of images in [0, 1]."""
        return {"pooled": self.model.features(x).mean(dim=(2, 3))}


def export_checkpoint(checkpoint: Path, data_root: Path, metrics_json: Path | None, out: Path,
                      class_head: str = "", threads: int = 2, transfer_folds: Path | None = None) -> float:
    """Export a `fit` checkpoint with metadata from the dataset manifest, the validation
    split's statistics and evaluate's JSON.

    `metrics_json` is evaluate's metrics.json (its headline figures become
    `terraspec.metrics`); None writes `{}`. `class_head` overrides the checkpoint's
    ("trunk" or "spectrum"); `transfer_folds` a leave-one-family-out directory whose folds
    set the transfer factors of the temperatures. Returns the ORT-vs-PyTorch max difference.
    """
    from terraspec_train.context import CONTEXT_FIELDS
    from terraspec_train.data.manifest import dataset_info, read_manifest
    from terraspec_train.train import load_checkpoint

    model, _ = load_checkpoint(checkpoint)
    if class_head:
        model.class_head = class_head
    man = read_manifest(data_root)
    stats = validation_statistics(model, data_root, threads, transfer_folds)
    cal = stats["calibration"]
    print(f"export: friction log-variance offset {stats['logvar_offset']:+.3f} (validation ±2σ coverage "
          f"{stats['coverage_before']:.3f} -> {stats['coverage_after']:.3f}); temperatures class "
          f"{cal['class_temperature']:.3f}, condition {cal['condition_temperature']:.3f}")
    embedding = fit_embedding(model, data_root, threads)
    print(f"export: embedding [N, {embedding['width']}] keeps {embedding['variance_kept']:.3f} of the pooled "
          "features' variance")
    figures = json.loads(metrics_json.read_text())["headline"] if metrics_json else {}
    info = contract.ModelInfo(
        wavelengths_nm=man["wavelengths_nm"], classes=man["classes"],
        class_prototypes=man["class_prototypes"], input_hw=model.preset.input_hw,
        preset=model.preset.name, metrics=figures, dataset=dataset_info(man),
        context_fields=list(CONTEXT_FIELDS), context_reference_exposure=model.context_reference,
        conditions=list(man["conditions"]), friction_prior=model.friction_prior.tolist(),
        residual_covariance=stats["residual_covariance"], novelty=stats["novelty"],
        embedding=embedding, calibration=cal)
    diff = export_model(model, info, out)
    size_mb = out.stat().st_size / 1e6
    print(f"export: {checkpoint} -> {out} ({size_mb:.1f} MB, opset {OPSET}, contract v{info.version}, "
          f"class head {model.class_head}), max |ORT - PyTorch| = {diff:.2e} (tolerance {ATOL:g})")
    return diff
