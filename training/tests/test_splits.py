"""Group splits by physical surface and the leakage check (which fails on a name split)."""

from __future__ import annotations

import numpy as np
import pytest

from terraspec_train.data import texture
from terraspec_train.data.leakage import check_split
from terraspec_train.data.spectra import TRAINED_CLASSES, UNSEEN_CLASSES, SpectralLibrary, load_library
from terraspec_train.data.splits import split_indices, split_library


@pytest.fixture(scope="module")
def lib():
    return load_library()


Pools = dict[str, dict[str, np.ndarray]]
Groups = dict[str, dict[str, list[str]]]


def _name_split(lib: SpectralLibrary, seed: int = 0) -> tuple[Pools, Groups]:
    """The generator-v1 split: per class, distinct earthlib *names* shuffled 70/15/15."""
    rng = np.random.default_rng([seed, 1])
    pools: Pools = {s: {} for s in ("train", "val", "test")}
    groups: Groups = {s: {} for s in ("train", "val", "test")}
    for cls in TRAINED_CLASSES:
        names = lib.names[cls]
        uniq = sorted(set(names))
        for s, ui in split_indices(len(uniq), rng).items():
            keep = {uniq[i] for i in ui}
            idx = [i for i, n in enumerate(names) if n in keep]
            pools[s][cls] = lib.spectra[cls][idx]
            groups[s][cls] = [lib.groups[cls][i] for i in idx]
    return pools, groups


def test_group_split_passes_the_leakage_check(lib):
    sp = split_library(lib, 0)
    held = [c for c in TRAINED_CLASSES if sp.held_out[c]]
    assert set(TRAINED_CLASSES) - set(held) == {"sand", "tile"}  # one surface each
    for cls, r in check_split(sp.pools, sp.groups, held).items():
        assert r.shared_groups == 0, cls
        assert r.test_to_train >= r.train_between_groups, cls
    for cls in held:
        sets = [set(sp.groups[s][cls]) for s in ("train", "val", "test")]
        assert all(sets) and not (sets[0] & sets[1]) and not (sets[0] & sets[2]) and not (sets[1] & sets[2])
    assert set(sp.pools["unseen"]) == set(UNSEEN_CLASSES)


def test_leakage_check_fails_on_the_old_name_split(lib):
    pools, groups = _name_split(lib)
    res = check_split(pools, groups, list(TRAINED_CLASSES))
    # Repeat readings of one surface on both sides: shared surfaces, and test spectra far
    # closer to train than independent surfaces are to each other.
    assert not res["asphalt"].ok and res["asphalt"].shared_groups > 0
    assert res["gravel"].test_to_train < 0.1 * res["gravel"].train_between_groups
    assert res["sand"].shared_groups > 0 and res["sand"].test_to_train < 1e-5
    assert sum(not r.ok for r in res.values()) >= 6


def test_split_is_deterministic_and_seeded(lib):
    a, b, c = split_library(lib, 0), split_library(lib, 0), split_library(lib, 1)
    assert a.groups["test"]["asphalt"] == b.groups["test"]["asphalt"]
    assert a.groups["test"]["soil"] != c.groups["test"]["soil"]


def test_photo_pools_are_per_split_and_not_per_class():
    pools = texture.PHOTO_POOLS
    for s, t in (("train", "val"), ("train", "test"), ("val", "test")):
        assert not set(pools[s]) & set(pools[t])
    # Textures no longer carry a photo: the class cannot pick one.
    tex = texture.make_texture("tile", np.random.default_rng(0), 48, 48, 0.5)
    assert not hasattr(tex, "photo")
    m = texture.modulation("photo", "test", 48, 48, np.random.default_rng(0))
    assert m.shape == (48, 48) and abs(m.mean()) < 1e-6 and abs(m.std() - 1) < 1e-6
