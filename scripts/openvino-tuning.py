#!/usr/bin/env python3
"""OpenVINO settings the `openvino-direct` provider could use, timed side by side on the
shipped model in bf16 with 2 threads (docs/benchmarks.md, "Tuning tried").

Needs the runtime's Python wheel, the version the daemon pins:
    python3 -m venv /tmp/ov && /tmp/ov/bin/pip install openvino==2026.5.0 numpy
    /tmp/ov/bin/python scripts/openvino-tuning.py [MODEL]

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
