"""Dataset manifest: what a generated dataset holds and how to regenerate it."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from terraspec_train.aliases import Json

#: Bumped whenever the generator's output for a given seed changes.
GENERATOR_VERSION = "3"
MANIFEST_NAME = "manifest.json"


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_manifest(root: Path, manifest: Json) -> None:
    """Write `manifest` as root/manifest.json."""
    (root / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")


def read_manifest(root: Path) -> Json:
    """Read root/manifest.json."""
    manifest: Json = json.loads((root / MANIFEST_NAME).read_text())
    return manifest


def dataset_hash(root: Path, splits: list[str]) -> str:
    """sha256 over the splits' array contents (names, dtypes, shapes, bytes), splits sorted.

    Hashes contents rather than files: .npz archives carry zip timestamps.
    """
    h = hashlib.sha256()
    for s in sorted(splits):
        with np.load(root / f"{s}.npz") as z:
            for k in sorted(z.files):
                a = np.ascontiguousarray(z[k])
                h.update(f"{s}/{k}:{a.dtype.str}:{a.shape}".encode())
                h.update(a.tobytes())
    return h.hexdigest()


def dataset_info(manifest: Json) -> Json:
    """The `terraspec.dataset` metadata object for a model trained on `manifest`."""
    return {"generator_version": manifest["generator_version"], "seed": manifest["seed"],
            "hash": manifest["hash"], "sizes": manifest["sizes"]}
