import numpy as np
import pytest

from rbpf.paths import PathTree
from rbpf.resample import neff, normalized, systematic


def test_systematic_is_unbiased():
    rng = np.random.default_rng(0)
    w = rng.random(7) ** 3
    w /= w.sum()
    counts = np.zeros(7)
    trials = 20000
    for _ in range(trials):
        counts += np.bincount(systematic(w, rng), minlength=7)
    np.testing.assert_allclose(counts / trials, 7 * w, atol=0.02)


def test_systematic_copies_floor_or_ceil():
    rng = np.random.default_rng(1)
    w = normalized(rng.normal(size=50) * 3)
    for _ in range(100):
        c = np.bincount(systematic(w, rng), minlength=50)
        assert np.all(c >= np.floor(50 * w) - 1e-9) and np.all(c <= np.ceil(50 * w) + 1e-9)


def test_neff():
    assert neff(np.full(10, 0.1)) == pytest.approx(10)
    assert neff(np.array([1.0, 0, 0])) == pytest.approx(1)


def test_path_tree_shares_and_prunes():
    t = PathTree(capacity=4)
    nodes = t.extend(np.full(3, -1), np.zeros((3, 3)), 0)
    for k in range(1, 5):
        nodes = t.extend(nodes, np.full((3, 3), float(k)), k)
        nodes = nodes[[0, 0, 1]]                    # resample: particle 2 dies
    scans, poses = t.path(nodes[2])
    assert scans.tolist() == [0, 1, 2, 3, 4]
    before = [t.path(n)[1].tolist() for n in nodes]
    size = t.size
    nodes = t.prune(nodes)
    assert t.size < size
    assert [t.path(n)[1].tolist() for n in nodes] == before
    assert t.distinct_ancestors(nodes, 4) == 1
