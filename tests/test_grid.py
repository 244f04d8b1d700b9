import math

import numpy as np
import pytest

from rbpf.grid import GridSet
from rbpf.mapper import SensorModel, integrate_scan

MODEL = SensorModel(max_range=20.0, max_urange=10.0)


def _scan(nb=90):
    return np.full(nb, 4.0, dtype=np.float32), np.linspace(-np.pi, np.pi, nb, endpoint=False)


def test_fork_shares_and_writes_copy():
    g = GridSet(1, 0.1, tile_shift=3)
    r, a = _scan()
    integrate_scan(g, [0], np.zeros((1, 3)), np.zeros(3), r, a, MODEL)
    used = g.tiles_in_use
    before = g.window(0, -60, -60, 120, 120).copy()
    g.fork([0, 0, 0])
    assert g.tiles_in_use == used                        # forking copies no tile
    assert np.all(g.ref[g.tables[0][g.tables[0] >= 0]] == 3)
    # write through fork 1 only
    integrate_scan(g, [1], np.array([[0.3, 0.0, 0.0]]), np.zeros(3), r, a, MODEL)
    np.testing.assert_array_equal(g.window(0, -60, -60, 120, 120), before)
    np.testing.assert_array_equal(g.window(2, -60, -60, 120, 120), before)
    assert not np.array_equal(g.window(1, -60, -60, 120, 120), before)
    assert g.tiles_in_use > used


def test_counts_return_to_zero_and_tiles_are_reused():
    g = GridSet(1, 0.1, tile_shift=3)
    r, a = _scan()
    integrate_scan(g, [0], np.zeros((1, 3)), np.zeros(3), r, a, MODEL)
    g.fork(np.zeros(5, dtype=int))
    for k in range(5):
        integrate_scan(g, [k], np.array([[0.1 * k, 0.0, 0.0]]), np.zeros(3), r, a, MODEL)
    peak_cap = g.capacity
    peak_use = g.tiles_in_use
    assert g.peak_in_use == peak_use                     # the most tiles held at once, so far now
    g.fork([2])          # drop all but one
    live = set(g.tables[0][g.tables[0] >= 0].tolist())
    assert all(g.ref[t] == 1 for t in live)
    assert g.tiles_in_use == len(live)
    from rbpf.grid import _release

    _release(g.tables, g.ref, g.free_stack, g.free_top)     # every map dropped
    g.tables[:] = -1
    assert g.tiles_in_use == 0
    assert np.all(g.ref == 0)
    # reuse: the pool does not grow for the same work again
    integrate_scan(g, [0], np.zeros((1, 3)), np.zeros(3), r, a, MODEL)
    assert g.capacity == peak_cap
    assert g.peak_in_use == peak_use > g.tiles_in_use    # a peak is kept when tiles are freed


def test_grows_in_every_direction():
    g = GridSet(1, 0.05, tile_shift=4)
    r = np.array([9.0], dtype=np.float32)
    for x, y, t in [(0, 0, 0), (-100, -50, np.pi), (200, 80, 0.5), (-7, 300, -2.0)]:
        integrate_scan(g, [0], np.array([[x, y, t]]), np.zeros(3), r, np.zeros(1), MODEL)
    for x, y, t in [(0, 0, 0), (-100, -50, np.pi), (200, 80, 0.5), (-7, 300, -2.0)]:
        ex, ey = x + 9.0 * np.cos(t), y + 9.0 * np.sin(t)
        i, j = math.floor(ex / 0.05), math.floor(ey / 0.05)
        assert g.window(0, int(i), int(j), 1, 1)[0, 0] > 0      # the hit cell
        i0, j0 = math.floor((x + 0.01) / 0.05), math.floor((y + 0.01) / 0.05)
        assert g.window(0, int(i0), int(j0), 1, 1)[0, 0] < 0    # the laser's own cell is free


def test_pool_growth_moves_every_tile():
    """Growing the pool copies each tile (in chunks, handing the old memory back as it goes): the maps read
    the same after as before, for chunks smaller than, equal to and larger than a tile."""
    from rbpf.grid import _move_rows

    rng = np.random.default_rng(1)
    for chunk in (1, 4096, 20 * 1024, 1 << 30):
        src = rng.random((37, 8, 8, 5)).astype(np.float32)
        want = src.copy()
        dst = np.empty((50, 8, 8, 5), dtype=np.float32)
        _move_rows(src, dst, chunk_bytes=chunk)
        np.testing.assert_array_equal(dst[:37], want)


def test_discard_hands_the_pool_back_and_the_set_stays_usable():
    r, a = _scan()
    g = GridSet(2, 0.1, tile_shift=3)
    integrate_scan(g, [0, 1], np.zeros((2, 3)), np.zeros(3), r, a, MODEL)
    peak = g.peak_in_use
    assert peak > 0 and g.capacity > 0
    g.discard()
    assert g.capacity == 0 and g.tiles_in_use == 0 and g.pool.nbytes == 0 and g.state.nbytes == 0
    assert g.peak_in_use == peak and g.n_maps == 2
    assert np.all(g.window(0, -60, -60, 120, 120) == 0.0)          # no map left
    # written again, it holds what a new set would
    fresh = GridSet(2, 0.1, tile_shift=3)
    for s in (g, fresh):
        integrate_scan(s, [1], np.array([[0.2, 0.1, 0.3]]), np.zeros(3), r, a, MODEL)
    np.testing.assert_array_equal(g.window(1, -60, -60, 120, 120), fresh.window(1, -60, -60, 120, 120))


def _counts_from_tables(g):
    ref = np.zeros(g.capacity, dtype=np.int64)
    t = g.tables[g.tables >= 0]
    np.add.at(ref, t, 1)
    return ref


def _maps(g):
    return [g.window(k, -80, -80, 160, 160, channel=c) for k in range(g.n_maps) for c in (0, 1, 2)]


def test_integrating_once_per_parent_then_adopting_equals_integrating_every_copy():
    """The filter's resampling order: copies of one parent (one pose, one map) integrate the scan once, into
    the first copy, and the others adopt its map; the maps must equal those of every copy integrating it."""
    r, a = _scan()
    poses = np.array([[0.0, 0.0, 0.0], [0.35, 0.1, 0.2], [-0.2, 0.3, -0.1], [0.1, -0.4, 0.5]])
    idx = np.array([1, 1, 1, 3])                       # parents drawn (systematic: sorted), 0 and 2 not drawn
    sets = []
    for once in (False, True):
        g = GridSet(1, 0.1, tile_shift=3, log_odds=False)
        integrate_scan(g, [0], np.zeros((1, 3)), np.zeros(3), r, a, MODEL)
        g.fork(np.zeros(4, dtype=int))
        integrate_scan(g, np.arange(4), poses, np.zeros(3), r, a, MODEL)   # the particles' maps differ now
        moved = poses[idx] + np.array([0.05, 0.0, 0.0])
        if once:
            g.fork(idx)
            _, first, inv = np.unique(idx, return_index=True, return_inverse=True)
            integrate_scan(g, first, moved[first], np.zeros(3), r, a, MODEL)
            g.adopt(first[inv])
        else:
            g.fork(idx)
            integrate_scan(g, np.arange(4), moved, np.zeros(3), r, a, MODEL)
        np.testing.assert_array_equal(g.ref, _counts_from_tables(g))            # counts match the tables
        free = g.free_stack[:g.free_top[0]]
        assert np.all(g.ref[free] == 0) and np.unique(free).size == free.size == g.capacity - g.tiles_in_use
        sets.append((g, _maps(g)))
    (g0, m0), (g1, m1) = sets
    for x, y in zip(m0, m1):
        np.testing.assert_array_equal(x, y)
    assert np.array_equal(g1.tables[0], g1.tables[2])                  # the copies share every tile
    assert g1.tiles_in_use < g0.tiles_in_use                          # the copies' own tiles are not made


def test_adopt_refuses_a_source_that_is_not_its_own():
    g = GridSet(3, 0.1, tile_shift=3)
    with pytest.raises(ValueError, match="adopt"):
        g.adopt([1, 2, 2])


@pytest.mark.parametrize("seed", range(6))
def test_fork_in_place_equals_fork_by_copy(seed):
    """Sorted parents (systematic resampling's) fork the tables in place: the same maps, tile for tile, as
    copying the tables, with counts that match them and every tile no map holds on the free list."""
    rng = np.random.default_rng(seed)
    r, a = _scan()
    n = 7
    g = GridSet(1, 0.1, tile_shift=3, log_odds=False)
    integrate_scan(g, [0], np.zeros((1, 3)), np.zeros(3), r, a, MODEL)
    g.fork(np.zeros(n, dtype=int))
    integrate_scan(g, np.arange(n), rng.normal(0.0, 0.3, (n, 3)), np.zeros(3), r, a, MODEL)
    parents = np.sort(rng.integers(0, n, n))
    expect = g.tables[parents].copy()
    maps = [g.window(int(p), -80, -80, 160, 160, channel=1) for p in parents]
    g.fork(parents)
    np.testing.assert_array_equal(g.tables, expect)
    np.testing.assert_array_equal(g.ref, _counts_from_tables(g))
    free = g.free_stack[:g.free_top[0]]
    assert np.all(g.ref[free] == 0) and np.unique(free).size == free.size == g.capacity - g.tiles_in_use
    for k in range(n):
        np.testing.assert_array_equal(g.window(k, -80, -80, 160, 160, channel=1), maps[k])


@pytest.mark.parametrize("log_odds", [True, False])
def test_dense_map_equals_the_cells_read_one_by_one(log_odds):
    """dense_map against a slow reference: every cell of the tiles' extent read through window() one at a
    time, p = 1 - 1 / (1 + exp(l)) (or hits / visits), NaN where never visited, then cut to the visited
    cells' bounding box."""
    from rbpf.grid import HITS, LO, VISITS
    from rbpf.maps import dense_map

    g = GridSet(1, 0.1, tile_shift=3, log_odds=log_odds)
    r, a = _scan()
    r[::7] = 25.0                                        # no-returns: rays cut at max_urange, partial tiles
    for pose in ([0.0, 0.0, 0.0], [1.3, -0.4, 0.7], [-2.1, 0.9, 2.0]):
        integrate_scan(g, [0], np.array([pose]), np.zeros(3), r, a, MODEL)
    i0, j0, i1, j1 = g.extent_cells(0)
    ref = np.full((j1 - j0, i1 - i0), np.nan)
    for j in range(j0, j1):
        for i in range(i0, i1):
            v = g.window(0, i, j, 1, 1, VISITS)[0, 0]
            if v > 0:
                if log_odds:
                    lo = float(g.window(0, i, j, 1, 1, LO)[0, 0])
                    ref[j - j0, i - i0] = 1.0 - 1.0 / (1.0 + math.exp(lo))
                else:
                    ref[j - j0, i - i0] = g.window(0, i, j, 1, 1, HITS)[0, 0] / v
    rows = np.flatnonzero(np.isfinite(ref).any(axis=1))
    cols = np.flatnonzero(np.isfinite(ref).any(axis=0))
    ref = ref[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
    prob, origin = dense_map(g, 0)
    assert prob.dtype == np.float32 and prob.shape == ref.shape
    assert origin == pytest.approx(((i0 + cols[0]) * 0.1, (j0 + rows[0]) * 0.1))
    np.testing.assert_array_equal(np.isnan(prob), np.isnan(ref))
    np.testing.assert_allclose(prob[np.isfinite(prob)], ref[np.isfinite(ref)], rtol=0, atol=1e-6)


def test_map_quality_in_chunks_equals_the_whole_map_at_once(monkeypatch):
    """map_quality steps through the map in chunks: the same figures as the formulas over every cell at once."""
    from rbpf import maps

    rng = np.random.default_rng(5)
    prob = rng.random((301, 257)).astype(np.float32)
    prob[rng.random(prob.shape) < 0.3] = np.nan
    prob[:7] = 0.999
    known = prob[np.isfinite(prob)].astype(np.float64)
    p = np.clip(known, 1e-6, 1 - 1e-6)
    ent = -(p * np.log2(p) + (1 - p) * np.log2(1 - p))
    monkeypatch.setattr(maps, "QUALITY_CHUNK", 1000)
    q = maps.map_quality(prob[3:, 5:])        # a view that is not contiguous, as the cropped maps are
    sub = prob[3:, 5:]
    ks = sub[np.isfinite(sub)].astype(np.float64)
    ps = np.clip(ks, 1e-6, 1 - 1e-6)
    assert q["observed_cells"] == ks.size
    assert q["occupied_fraction"] == pytest.approx(np.mean(ks > 0.65), abs=1e-15)
    assert q["free_fraction"] == pytest.approx(np.mean(ks < 0.196), abs=1e-15)
    assert q["confident_fraction"] == pytest.approx(np.mean((ks > 0.65) | (ks < 0.196)), abs=1e-15)
    assert q["mean_entropy_bits"] == pytest.approx(np.mean(-(ps * np.log2(ps) + (1 - ps) * np.log2(1 - ps))),
                                                   rel=1e-12)
    whole = maps.map_quality(prob)
    assert whole["observed_cells"] == known.size
    assert whole["mean_entropy_bits"] == pytest.approx(ent.mean(), rel=1e-12)
