"""`bench`: inference throughput of RS-Net on this CPU, PyTorch eager and ONNX Runtime.

The PyTorch figures are the peer baseline for the daemon's ONNX Runtime engine; the ORT
figures at several input sizes justify the `cell` preset's input size.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from tqdm import tqdm

from terraspec_train import contract
from terraspec_train.aliases import Json
from terraspec_train.export import ContractWrapper, to_onnx
from terraspec_train.model import PRESETS, RSNet

N_BANDS, N_CLASSES = 61, 8


def _rate(fn: Callable[[], object], batch: int, seconds: float) -> float:
    fn()  # warm-up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += batch
    return n / (time.perf_counter() - t0)


def bench_size(hw: int, batches: list[int], threads: list[int], seconds: float) -> list[Json]:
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
            c = np.zeros((b, model.n_context), np.float32)
            ct = torch.from_numpy(c)
            with torch.no_grad():
                eager = _rate(partial(wrapped, xt, ct), b, seconds)
            feeds = {contract.INPUT_NAME: x, contract.CONTEXT_NAME: c}
            onnxrt = _rate(partial(sess.run, None, feeds), b, seconds)
            rows.append({"input": f"{hw}x{hw}", "threads": th, "batch": b,
                         "torch_img_s": round(eager, 1), "ort_img_s": round(onnxrt, 1)})
    return rows


def bench(sizes: list[int], batches: list[int], threads: list[int], seconds: float, out: Path | None) -> list[Json]:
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


def cpu_name() -> str:
    """The CPU's model name (/proc/cpuinfo; platform.processor() elsewhere)."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_flags() -> list[str]:
    """The bf16-relevant CPU flags present (AVX-512, AVX512-BF16, AMX)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    flags = set(next((ln.split(":", 1)[1].split() for ln in text.splitlines() if ln.startswith("flags")), []))
    return sorted(f for f in ("avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "amx_int8") if f in flags)


class _TrainStep:
    """One variant's model, optimizer and fixed batch; `step()` is one training step
    (forward, joint loss, backward, Adam) of model v2."""

    def __init__(self, variant: str, batch: int) -> None:
        from terraspec_train.train import autocast, joint_loss

        torch.manual_seed(0)
        self.variant, self.batch = variant, batch
        self.model = RSNet(PRESETS["cell"], N_BANDS, N_CLASSES).train()
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4)
        self.fwd: torch.nn.Module = torch.compile(self.model) if variant.endswith("compile") else self.model  # type: ignore[assignment]
        self.precision = "bf16" if variant.startswith("bf16") else "fp32"
        self._autocast, self._loss = autocast, joint_loss
        g = torch.Generator().manual_seed(0)
        self.x = torch.rand(batch, 3, 48, 48, generator=g)
        self.ctx = torch.randn(batch, 4, generator=g)
        self.spec = torch.rand(batch, N_BANDS, generator=g)
        self.lab = torch.randint(0, N_CLASSES, (batch,), generator=g)
        self.cond = torch.randint(0, 3, (batch,), generator=g)
        self.fr = torch.rand(batch, generator=g)
        self.losses: list[float] = []
        self.rates: list[float] = []
        t0 = time.perf_counter()
        self.step()
        self.step()  # warm-up (and compilation)
        self.warmup_s = time.perf_counter() - t0

    def step(self) -> None:
        with self._autocast(self.precision, torch.device("cpu")):
            out = self.fwd(self.x, self.ctx, all_outputs=True)
        loss, _ = self._loss(out, self.spec, self.lab, self.fr, self.cond)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.losses.append(float(loss.detach()))

    def measure(self, steps: int) -> None:
        t0 = time.perf_counter()
        for _ in range(steps):
            self.step()
        self.rates.append(self.batch * steps / (time.perf_counter() - t0))

    def row(self, threads: int) -> Json:
        return {"variant": self.variant, "precision": self.precision, "compiled": self.variant.endswith("compile"),
                "batch": self.batch, "threads": threads, "samples_per_s": round(float(np.median(self.rates)), 1),
                "samples_per_s_rounds": [round(r, 1) for r in self.rates], "warmup_s": round(self.warmup_s, 1),
                "loss_first": round(self.losses[0], 4), "loss_last": round(self.losses[-1], 4)}


def _loadavg() -> list[float]:
    try:
        return [float(v) for v in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


def bench_train(variants: list[str], batch: int, steps: int, threads: int, out: Path | None,
                rounds: int = 3) -> Json:
    """Training throughput of model v2 per variant (fp32, bf16 autocast, + torch.compile),
    measured in one process in alternating rounds (so a change of machine load hits every
    variant alike; the median round is reported); prints and optionally writes JSON.

    The losses after the same steps from the same start say whether bf16 changes the
    optimisation (`loss_last`)."""
    torch.set_num_threads(threads)
    runs: list[_TrainStep] = []
    rows: list[Json] = []
    for v in variants:
        try:
            runs.append(_TrainStep(v, batch))
        except Exception as e:  # noqa: BLE001  (torch.compile may need a compiler this machine lacks)
            rows.append({"variant": v, "error": f"{type(e).__name__}: {str(e)[:300]}"})
            print(json.dumps(rows[-1]), flush=True)
    load_before = _loadavg()
    for _ in range(rounds):
        for run in list(runs):
            try:
                run.measure(steps)
            except Exception as e:  # noqa: BLE001  (a variant that fails is reported, not fatal)
                rows.append({"variant": run.variant, "error": f"{type(e).__name__}: {str(e)[:300]}"})
                runs.remove(run)
    rows += [run.row(threads) for run in runs]
    for r in rows:
        print(json.dumps(r), flush=True)
    ok = [r for r in rows if "samples_per_s" in r]
    result = {"cpu": cpu_name(), "cpu_flags": cpu_flags(), "cores": os.cpu_count(), "torch": torch.__version__,
              "threads": threads, "batch": batch, "steps_per_round": steps, "rounds": rounds,
              "loadavg_before": load_before, "loadavg_after": _loadavg(), "rows": rows,
              "fastest": max(ok, key=lambda r: r["samples_per_s"])["variant"] if ok else None}
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: result[k] for k in ("cpu", "cpu_flags", "fastest", "loadavg_before", "loadavg_after")}))
    return result
