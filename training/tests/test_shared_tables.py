"""Tables the Rust side reads too: the metadata key names, the I/O table and the novelty
reference of the committed contract-3 model (the daemon's torch-free contract tests, whose
fixtures derive from it, score against it)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from terraspec_train import contract
from terraspec_train.fixtures import write_model_novelty_reference

REPO = Path(__file__).resolve().parents[2]


def test_contract_keys_are_the_shared_table() -> None:
    table = json.loads((REPO / "models" / "metadata-keys.json").read_text())
    ours = {name: getattr(contract, name) for name in dir(contract) if name.startswith("KEY_")}
    assert ours == table


def test_the_io_table_is_the_shared_one() -> None:
    table = json.loads((REPO / "models" / "model-io.json").read_text())
    sides = (("inputs", contract.INPUTS), ("outputs", contract.OUTPUTS))
    ours = {side: [vars(s) for s in specs] for side, specs in sides}
    assert ours == table


def test_the_committed_novelty_reference_is_the_shipped_models(tmp_path: Path) -> None:
    fresh = tmp_path / "reference.json"
    write_model_novelty_reference(REPO / "models" / "terraspec-rsnet-cell.onnx", fresh)
    committed = json.loads((REPO / "tests" / "fixtures" / "novelty-reference.json").read_text())
    now = json.loads(fresh.read_text())
    assert np.array_equal(np.asarray(committed["spectra"]), np.asarray(now["spectra"])), (
        "tests/fixtures/novelty-reference.json is stale: rerun terraspec-train novelty-reference "
        "models/terraspec-rsnet-cell.onnx tests/fixtures/novelty-reference.json")
    assert np.allclose(committed["scores"], now["scores"], rtol=0, atol=1e-9)
