"""`bench`: inference throughput of RS-Net on this CPU, PyTorch eager and ONNX Runtime.

The PyTorch figures are the peer baseline for the daemon's ONNX Runtime engine; the ORT
figures at several input sizes justify the `cell` preset's input size.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from tqdm import tqdm

from terraspec_train import contract
from terraspec_train.export import ContractWrapper, to_onnx
from terraspec_train.model import PRESETS, RSNet

N_BANDS, N_CLASSES = 61, 8


def _rate(fn, batch: int, seconds: float) -> float:
    fn()  # warm-up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += batch
    return n / (time.perf_counter() - t0)


def bench_size(hw: int, batches: list[int], threads: list[int], seconds: float) -> list[dict]:
    """img/s for the cell architecture at hw x hw: PyTorch eager and ORT, per batch/threads."""
    model = RSNet(replace(PRESETS["cell"], input_hw=(hw, hw)), N_BANDS, N_CLASSES).eval()
    wrapped = ContractWrapper(model).eval()
    onnx_bytes = to_onnx(model).SerializeToString()
    rows = []
    for th in threads:
        torch.set_num_threads(th)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = th
        sess = ort.InferenceSession(onnx_bytes, opts, providers=["CPUExecutionProvider"])
        for b in batches:
            x = np.random.default_rng(0).integers(0, 256, (b, hw, hw, 3), dtype=np.uint8)
            xt = torch.from_numpy(x)
            with torch.no_grad():
                eager = _rate(lambda: wrapped(xt), b, seconds)
            onnxrt = _rate(lambda: sess.run(None, {contract.INPUT_NAME: x}), b, seconds)
            rows.append({"input": f"{hw}x{hw}", "threads": th, "batch": b,
                         "torch_img_s": round(eager, 1), "ort_img_s": round(onnxrt, 1)})
    return rows


def bench(sizes: list[int], batches: list[int], threads: list[int], seconds: float, out: Path | None) -> list[dict]:
    """Run all configurations, print a Markdown table, optionally write JSON."""
    rows = []
    for hw in tqdm(sizes, desc="bench", unit="size"):
        rows += bench_size(hw, batches, threads, seconds)
    print("| input | threads | batch | PyTorch eager img/s | ONNX Runtime img/s |")
    print("| --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['input']} | {r['threads']} | {r['batch']} | {r['torch_img_s']} | {r['ort_img_s']} |")
    if out:
        out.write_text(json.dumps(rows, indent=1) + "\n")
    best = max(rows, key=lambda r: r["ort_img_s"])
    print(f"bench: {len(rows)} configurations; fastest ORT {best['ort_img_s']} img/s "
          f"({best['input']}, batch {best['batch']}, {best['threads']} threads)")
    return rows
