#!/usr/bin/env python3
"""OpenVINO settings the `openvino-direct` provider could use, timed side by side on the
shipped model in bf16 with 2 threads (docs/benchmarks.md, "Tuning tried").

Needs the runtime's Python wheel, the version the daemon pins:
    python3 -m venv /tmp/ov && /tmp/ov/bin/pip install openvino==2026.5.0 numpy
    /tmp/ov/bin/python scripts/openvino-tuning.py [MODEL]
    /tmp/ov/bin/python scripts/openvino-tuning.py [MODEL] --int8   # + onnxruntime==1.31.1 pillow

With --int8 it quantises the model instead (ONNX Runtime's static QDQ, int8 weights per
channel, uint8 activations calibrated on the first 256 patches of models/check-batch.png)
and judges it as the provider check would, on the other 256 against the CPU EP in fp32:
spectrum MSE, class agreement, and b32 / b48 time in OpenVINO beside the bf16 model.

Variants: the dynamic batch the daemon compiles; a static batch shape; CPU pinning off;
and two streams of one thread each running half the batch at once. Each is timed in a
process of its own (compiled models in one process share and disturb each other's
threads), the processes alternating over three rounds; the median of each is printed.
"""
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import openvino as ov

MODEL = sys.argv[1] if len(sys.argv) > 1 and not sys.argv[1].startswith("--") else str(Path(__file__).resolve().parent.parent / "models/terraspec-rsnet-cell.onnx")
BASE = {"INFERENCE_NUM_THREADS": 2, "INFERENCE_PRECISION_HINT": "bf16"}
core = ov.Core()
rng = np.random.default_rng(0)


def inputs(b):
    return {"rgb": rng.integers(0, 255, (b, 48, 48, 3), dtype=np.uint8), "context": rng.random((b, 4), dtype=np.float32)}


def compiled(static, extra):
    m = core.read_model(MODEL)
    if static:
        m.reshape({"rgb": [static, 48, 48, 3], "context": [static, 4]})
    return core.compile_model(m, "CPU", {**BASE, **extra})


def one_request(static, extra, b):
    r, x = compiled(static, {"PERFORMANCE_HINT": "LATENCY", **extra}).create_infer_request(), inputs(b)
    return lambda: r.infer(x)


def two_streams(b):
    c = compiled(b // 2, {"PERFORMANCE_HINT": "THROUGHPUT", "NUM_STREAMS": 2})
    pairs = [(c.create_infer_request(), inputs(b // 2)) for _ in range(2)]

    def run():
        for r, x in pairs:
            r.start_async(x)
        for r, _ in pairs:
            r.wait()
    return run


VARIANTS = {
    "dynamic": lambda b: one_request(None, {}, b),
    "static": lambda b: one_request(b, {}, b),
    "dynamic, pinning off": lambda b: one_request(None, {"ENABLE_CPU_PINNING": False}, b),
    "2 streams x half": two_streams,
}


def time_one(name, b):
    """Times variant `name` at batch `b` in this process: 20 warm-up runs, 40 timed (ms)."""
    run = VARIANTS[name](b)
    for _ in range(20):
        run()
    out = []
    for _ in range(40):
        t = time.perf_counter()
        run()
        out.append((time.perf_counter() - t) * 1e3)
    return out


def int8_check():
    """Quantises MODEL and prints the check's figures for it and for bf16 (see the doc)."""
    import onnxruntime as ort
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process
    from PIL import Image

    grid = np.asarray(Image.open(Path(MODEL).parent / "check-batch.png"))
    patches = grid.reshape(16, 48, 32, 48, 3).transpose(0, 2, 1, 3, 4).reshape(512, 48, 48, 3)
    context = np.zeros((512, 4), np.float32)

    class Calibration(CalibrationDataReader):
        def __init__(self):
            self.at = 0

        def get_next(self):
            if self.at >= 256:
                return None
            self.at += 32
            return {"rgb": patches[self.at - 32:self.at], "context": context[self.at - 32:self.at]}

    quant_pre_process(MODEL, "/tmp/terraspec-pre.onnx", skip_symbolic_shape=True)
    quantize_static("/tmp/terraspec-pre.onnx", "/tmp/terraspec-int8.onnx", Calibration(), quant_format=QuantFormat.QDQ,
                    per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
    held = {"rgb": patches[256:], "context": context[256:]}
    cpu = ort.InferenceSession(MODEL, providers=["CPUExecutionProvider"])
    ref = dict(zip([o.name for o in cpu.get_outputs()], cpu.run(None, held)))
    for tag, path in (("bf16", MODEL), ("int8", "/tmp/terraspec-int8.onnx")):
        m = core.read_model(path)
        r = core.compile_model(m, "CPU", {**BASE, "PERFORMANCE_HINT": "LATENCY"}).create_infer_request()
        out = {k.get_any_name(): v for k, v in r.infer(held).items()}
        mse = float(np.mean((out["spectrum"] - ref["spectrum"]) ** 2))
        agree = float(np.mean(out["class_logits"].argmax(1) == ref["class_logits"].argmax(1)))
        ms = []
        for b in (32, 48):
            x = {"rgb": patches[:b], "context": context[:b]}
            for _ in range(10):
                r.infer(x)
            t = []
            for _ in range(30):
                t0 = time.perf_counter()
                r.infer(x)
                t.append((time.perf_counter() - t0) * 1e3)
            ms.append(statistics.median(t))
        print(f"{tag}: spectrum MSE {mse:.3g}, class agreement {agree:.4f}, b32 {ms[0]:.2f} ms, b48 {ms[1]:.2f} ms")


if "--int8" in sys.argv:
    int8_check()
    sys.exit(0)

if "--one" in sys.argv:
    name, b = sys.argv[sys.argv.index("--one") + 1], int(sys.argv[sys.argv.index("--one") + 2])
    print(" ".join(f"{t:.4f}" for t in time_one(name, b)))
    sys.exit(0)

for b in (32, 48):
    times = {k: [] for k in VARIANTS}
    for _ in range(3):
        for k in VARIANTS:
            out = subprocess.run([sys.executable, __file__, MODEL, "--one", k, str(b)], capture_output=True, text=True, check=True)
            times[k] += [float(t) for t in out.stdout.split()]
    print(f"b{b}: " + ", ".join(f"{k} {statistics.median(v):.2f} ms" for k, v in times.items()), flush=True)
