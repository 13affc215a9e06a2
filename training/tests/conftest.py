"""Shared tiny fixtures: a dataset and a briefly trained checkpoint (session-scoped)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from terraspec_train import hand_features
from terraspec_train.data.generate import make_dataset
from terraspec_train.train import FitConfig, fit

#: Multiples of 3 families x 8 classes x 3 conditions where it matters (train, test).
TINY = {"train": 72, "val": 24, "test": 72, "unseen": 9, "demo": 24}


#: Boosting rounds of the hand-feature baseline in the tests: 72 tiny training patches fit
#: long before the 300 a real dataset gets, and the rounds past that took about a third of
#: the slowest test (the tests check what the evaluation reports, not the baseline's score).
TEST_BOOST_ITERATIONS = 20


@pytest.fixture(scope="session", autouse=True)
def few_boosting_rounds() -> Iterator[None]:
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(hand_features, "BOOST_ITERATIONS", TEST_BOOST_ITERATIONS)
        yield


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("data")
    make_dataset(root, seed=3, sizes=TINY)
    return root


@pytest.fixture(scope="session")
def tiny_run(tiny_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    torch.manual_seed(0)
    fit(FitConfig(data=str(tiny_data), out=str(out), epochs=1, batch_size=16, threads=1))
    return out
