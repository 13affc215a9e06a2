"""Type aliases shared across the package."""

from __future__ import annotations

from typing import Any

import numpy as np

#: A JSON object as the package reads and writes it (manifests, metrics, reports, ONNX
#: metadata, checkpoint state).
Json = dict[str, Any]

#: A split's arrays by name, rows aligned (what `data.generate.load_split` returns).
Arrays = dict[str, np.ndarray]
