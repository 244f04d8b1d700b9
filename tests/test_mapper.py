import math

import numpy as np
import pytest

from rbpf.grid import GridSet
from rbpf.mapper import SensorModel, integrate_scan
from rbpf.occupancy import probability
from reference import integrate_ref, logodds_update_ref
from rbpf.grid import LO
from scanmatch.tiles import HITS, MX, MY, QSCALE, STATE, VISITS, VISITS_MAX
from helpers import dense_cells


def _mean_bound(hits, res):
    """How far a cell's mean hit offset may lie from the exact mean: each hit's running-mean update rounds to
    half a unit of 1/QSCALE cell, and the errors add up to at most (hits + 1) / 4 units."""
    return (hits + 1) / 4.0 / QSCALE * res + 1e-12


@pytest.mark.parametrize("seed,ray_back", [(0, math.inf), (1, math.inf), (2, math.inf), (3, math.inf),
                                           (4, 0.0), (5, 0.35), (6, 1.0)])
def test_integrate_matches_reference(seed, ray_back):
    """Whole rays, and (the particles' maps with ``particleRays``) the hits alone, each traced back from its
    end cell by ray_back metres."""
    rng = np.random.default_rng(seed)
    model = SensorModel(l_occ=0.9, l_free=-0.45, l_0=0.1, l_min=-1.5, l_max=2.5, max_range=8.0, max_urange=6.0)
    g = GridSet(1, 0.1, tile_shift=3, prior=model.l_0)
    ref = {}
    nb = 37
    angles = np.linspace(-2.0, 2.0, nb)
    mount = np.array([0.12, -0.05, 0.3])
    for _ in range(6):
        pose = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi)])
        ranges = rng.uniform(0.2, 9.0, nb).astype(np.float32)
        ranges[rng.random(nb) < 0.1] = np.nan
        ranges[rng.random(nb) < 0.05] = np.inf
        ranges[rng.random(nb) < 0.05] = 0.0
        ranges[rng.random(nb) < 0.05] = -1.0
        integrate_scan(g, [0], pose[None], mount, ranges, angles, model, ray_back)
        integrate_ref(ref, pose, mount, ranges.astype(np.float64), angles, 0.1, model, ray_back)
    got = dense_cells(g)
    assert set(got) == set(ref) and len(ref) > 50
    for c, v in ref.items():
        np.testing.assert_allclose(got[c][:3], v[:3], rtol=1e-5, atol=1e-5, err_msg=str(c))   # lo, hits, visits
        if v[1] > 0:
            for d in (3, 4):
                assert abs(got[c][d] / got[c][1] - v[d] / v[1]) <= _mean_bound(v[1], 0.1), (c, got[c], v)


def test_maps_without_log_odds_count_the_same_to_the_bit():
    """The particles' maps keep no log-odds (5 bytes a cell): their counting model, mean hit points and states
    equal those of a full map fed the same scans, bit for bit, no-return rays and all."""
    rng = np.random.default_rng(9)
    model = SensorModel(max_range=8.0, max_urange=6.0)
    full = GridSet(2, 0.1, tile_shift=3)
    lean = GridSet(2, 0.1, tile_shift=3, log_odds=False)
    assert full.log_odds and not lean.log_odds
    assert (lean.tile_bytes, full.tile_bytes) == (64 * 5, 64 * (5 + 4))
    nb = 41
    angles = np.linspace(-2.0, 2.0, nb)
    for _ in range(8):
        poses = np.array([[rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi)] for _ in range(2)])
        ranges = rng.uniform(0.2, 9.0, nb).astype(np.float32)
        ranges[rng.random(nb) < 0.2] = np.inf
        for g in (full, lean):
            integrate_scan(g, [0, 1], poses, np.zeros(3), ranges, angles, model)
    for k in range(2):
        i0, j0, i1, j1 = full.extent_cells(k)
        assert lean.extent_cells(k) == (i0, j0, i1, j1)
        for ch in (HITS, VISITS, MX, MY, STATE):
            a = full.window(k, i0, j0, i1 - i0, j1 - j0, ch)
            b = lean.window(k, i0, j0, i1 - i0, j1 - j0, ch)
            assert np.array_equal(a, b), ch
    with pytest.raises(ValueError, match="no log-odds"):
        lean.window(0, 0, 0, 4, 4, LO)


def _state_ref(hits, visits, occ_thr):
    """The matcher's cell state, computed the slow way from the cell's counters."""
    if visits <= 0:
        return 0
    r = float(hits) / float(visits)
    return 2 if r > occ_thr else 1 if r >= occ_thr else 0


def _assert_states_follow_counters(g):
    """Every cell of every tile in use has the state byte of its counters; returns the states seen."""
    seen = set()
    for t in np.unique(g.tables[g.tables >= 0]):
        for a in range(g.tile_size):
            for b in range(g.tile_size):
                want = _state_ref(g.pool[t, a, b, HITS], g.pool[t, a, b, VISITS], g.occ_thr)
                assert g.state[t, a, b] == want, (g.occ_thr, t, a, b)
                seen.add(want)
    return seen


def test_cell_states_follow_the_counters():
    """Every cell's state byte (what the scan matcher reads) equals the state of its counters after scans into
    several maps, forks (shared tiles copied on the next write) and pool growth, for a threshold that
    hits / visits meets exactly (0.5: one hit in two visits) as well as the default."""
    for occ_thr in (0.5, 0.1):
        rng = np.random.default_rng(4)
        model = SensorModel(max_range=8.0, max_urange=6.0)
        g = GridSet(3, 0.1, tile_shift=3, capacity=4, occ_thr=occ_thr)
        nb = 41
        angles = np.linspace(-2.0, 2.0, nb)
        for step in range(12):
            poses = np.array([[rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)]
                              for _ in range(3)])
            ranges = (3.0 + 0.3 * np.sin(3 * angles) + rng.normal(0, 0.05, nb)).astype(np.float32)
            ranges[rng.random(nb) < 0.15] = np.inf
            integrate_scan(g, [0, 1, 2], poses, np.zeros(3), ranges, angles, model)
            if step % 4 == 3:
                g.fork([0, 0, 1])
        seen = _assert_states_follow_counters(g)
        assert seen == {0, 1, 2} if occ_thr == 0.5 else seen >= {0, 2}


def test_counters_halve_at_their_limit():
    """A cell visited VISITS_MAX times has both counters halved at its next visit (their ratio kept to within
    a count, hits at most visits), so they stay within their byte; its state follows the halved counters."""
    model = SensorModel(max_range=8.0, max_urange=6.0)
    g = GridSet(1, 0.1, tile_shift=3, log_odds=False)
    pose = np.array([[0.05, 0.05, 0.0]])   # one beam along row 0, from cell (0, 0) to its end in cell (10, 0)
    beam = (np.array([1.0]), np.array([0.0]))
    integrate_scan(g, [0], pose, np.zeros(3), *beam, model)

    def cell(i):
        t = g.tables[0, -g.toy, (i >> 3) - g.tox]
        return g.pool[t, 0, i & 7], g.state[t, 0, i & 7:(i & 7) + 1]

    assert VISITS_MAX == 255
    for hits_before, hit_after in ((VISITS_MAX - 5, 125 + 1), (VISITS_MAX, 128 + 1)):
        free, hit = cell(5), cell(10)
        free[0][VISITS], free[0][HITS] = VISITS_MAX, 101
        hit[0][VISITS], hit[0][HITS] = VISITS_MAX, hits_before
        integrate_scan(g, [0], pose, np.zeros(3), *beam, model)
        free, hit = cell(5), cell(10)
        assert (free[0][HITS], free[0][VISITS]) == (51, 128 + 1)                 # (101 + 1) / 2, (255 + 1) / 2 + 1
        assert (hit[0][HITS], hit[0][VISITS]) == (hit_after, 128 + 1)            # halved, then the hit counted
        for c, (h, v) in ((free, (51, 129)), (hit, (hit_after, 129))):
            assert c[1][0] == _state_ref(h, v, g.occ_thr)


def test_halved_counters_keep_the_ratio_of_the_unbounded_ones():
    """Hundreds of scans (two alternating, so cells see mixed hits and misses) halve the busy cells' counters
    again and again; every cell's hits / visits stays within what halving can move it from the reference's
    unbounded counts: each halving rounds by at most 1 / 128, and between halvings the bounded counts hold at
    least 128 visits, so the part of a period of scans not yet complete moves them by at most the period's
    visits / 128."""
    model = SensorModel(max_range=8.0, max_urange=6.0)
    g = GridSet(1, 0.1, tile_shift=3, log_odds=False)
    ref = {}
    nb = 29
    angles = np.linspace(-1.5, 1.5, nb)
    rng = np.random.default_rng(11)
    scans = [(np.array([0.03, -0.02, 0.01]), (2.0 + 0.4 * rng.random(nb)).astype(np.float32)),
             (np.array([-0.04, 0.05, -0.02]), (2.1 + 0.4 * rng.random(nb)).astype(np.float32))]
    periods = 200
    for _ in range(periods):
        for pose, ranges in scans:
            integrate_scan(g, [0], pose[None], np.zeros(3), ranges, angles, model)
            integrate_ref(ref, pose, np.zeros(3), ranges.astype(np.float64), angles, 0.1, model)
    got = dense_cells(g)
    assert set(got) == set(ref)
    halved = 0
    for c, v in ref.items():
        h, vis = got[c][1], got[c][2]
        assert h <= vis <= VISITS_MAX, c
        if v[2] > VISITS_MAX:
            halved += 1
        per_period = v[2] / periods
        assert abs(h / vis - v[1] / v[2]) <= (per_period + 2) / 128.0, (c, h, vis, v[1], v[2])
    assert halved > 50
    _assert_states_follow_counters(g)


def test_logodds_algebra_matches_the_seeds_formula():
    # l_t = l_{t-1} + inverse_model - l_0 ; p = 1 - 1 / (1 + exp(l))
    l0 = math.log(0.5 / 0.5)
    l_occ, l_free = math.log(0.7 / 0.3), math.log(0.4 / 0.6)
    l = l0
    for hit in (True, True, False, True):
        l = logodds_update_ref(l, hit, l_occ, l_free, l0, -10, 10)
    assert l == pytest.approx(3 * l_occ + l_free)
    # the same as the Bayes update in probabilities
    p = 0.5
    for z in (0.7, 0.7, 0.4, 0.7):
        p = z * p / (z * p + (1 - z) * (1 - p))
    assert probability(np.array([l]))[0] == pytest.approx(p)
    assert probability(np.array([0.0]))[0] == 0.5


def test_beam_rules_single_ray():
    g = GridSet(1, 1.0, tile_shift=2)
    model = SensorModel(l_occ=1.0, l_free=-0.5, max_range=10.0, max_urange=5.0, l_min=-9, l_max=9)
    # a hit at 3.5: cells 0..2 free, cell 3 occupied
    integrate_scan(g, [0], np.array([[0.5, 0.5, 0.0]]), np.zeros(3), np.array([3.0]), np.array([0.0]), model)
    lo = g.window(0, 0, 0, 8, 1)[0]
    np.testing.assert_allclose(lo[:5], [-0.5, -0.5, -0.5, 1.0, 0.0])
    # at maxRange (10): no hit, clears up to maxUrange (5 from x = 0.5 -> cell 5)
    g2 = GridSet(1, 1.0, tile_shift=2)
    integrate_scan(g2, [0], np.array([[0.5, 0.5, 0.0]]), np.zeros(3), np.array([10.0]), np.array([0.0]), model)
    lo = g2.window(0, 0, 0, 8, 1)[0]
    np.testing.assert_allclose(lo, [-0.5] * 6 + [0.0, 0.0])
    # beyond maxUrange but below maxRange: also no hit, cut at maxUrange
    g3 = GridSet(1, 1.0, tile_shift=2)
    integrate_scan(g3, [0], np.array([[0.5, 0.5, 0.0]]), np.zeros(3), np.array([7.0]), np.array([0.0]), model)
    np.testing.assert_allclose(g3.window(0, 0, 0, 8, 1)[0], [-0.5] * 6 + [0.0, 0.0])


def test_clamping():
    g = GridSet(1, 1.0, tile_shift=2)
    model = SensorModel(l_occ=1.0, l_free=-0.5, max_range=10.0, max_urange=5.0, l_min=-1.2, l_max=2.5)
    for _ in range(10):
        integrate_scan(g, [0], np.array([[0.5, 0.5, 0.0]]), np.zeros(3), np.array([3.0]), np.array([0.0]), model)
    lo = g.window(0, 0, 0, 4, 1)[0]
    np.testing.assert_allclose(lo, [-1.2, -1.2, -1.2, 2.5])


def test_no_return_rays_stop_at_occupied_cells():
    # a wall at cell 3 (one hit: log-odds 1.0, p 0.73); then a no-return ray along the same line
    model = SensorModel(l_occ=1.0, l_free=-0.5, max_range=10.0, max_urange=5.0, l_min=-9, l_max=9)
    pose, zero = np.array([[0.5, 0.5, 0.0]]), np.zeros(3)
    visits = []
    for stop, expect in ((True, [-1.0, -1.0, -1.0, 1.0, 0.0, 0.0]),       # cleared up to the wall, not beyond
                         (False, [-1.0, -1.0, -1.0, 0.5, -0.5, -0.5])):   # through the wall, to maxUrange
        g = GridSet(1, 1.0, tile_shift=2)
        m = model._replace(no_hit_stop=stop)
        integrate_scan(g, [0], pose, zero, np.array([3.0]), np.array([0.0]), m)
        integrate_scan(g, [0], pose, zero, np.array([10.0]), np.array([0.0]), m)
        np.testing.assert_allclose(g.window(0, 0, 0, 8, 1)[0][:6], expect)
        visits.append(g.window(0, 0, 0, 8, 1, VISITS)[0])
    # the counting model counts the visits either way
    np.testing.assert_array_equal(visits[0], visits[1])
    np.testing.assert_array_equal(visits[0][:7], [2, 2, 2, 2, 1, 1, 0])
    # a real return beyond maxUrange (below maxRange) did pass through: it clears as before
    g = GridSet(1, 1.0, tile_shift=2)
    integrate_scan(g, [0], pose, zero, np.array([3.0]), np.array([0.0]), model)
    integrate_scan(g, [0], pose, zero, np.array([7.0]), np.array([0.0]), model)
    np.testing.assert_allclose(g.window(0, 0, 0, 8, 1)[0][3:6], [0.5, -0.5, -0.5])
    # a cell below the occupied threshold (one hit, two misses: p 0.5) does not stop it; the wall behind it
    # (two hits at cell 5) does
    g = GridSet(1, 1.0, tile_shift=2)
    integrate_scan(g, [0], pose, zero, np.array([3.0]), np.array([0.0]), model)
    integrate_scan(g, [0], pose, zero, np.array([5.0]), np.array([0.0]), model._replace(max_urange=9.0))
    integrate_scan(g, [0], pose, zero, np.array([5.0]), np.array([0.0]), model._replace(max_urange=9.0))
    assert g.window(0, 0, 0, 8, 1)[0][3] == 0.0
    integrate_scan(g, [0], pose, zero, np.array([10.0]), np.array([0.0]), model)
    np.testing.assert_allclose(g.window(0, 0, 0, 8, 1)[0][3:7], [-0.5, -1.5, 2.0, 0.0])
    # within one scan, a no-return ray stops at the end cell of another beam's hit
    g = GridSet(1, 1.0, tile_shift=2)
    integrate_scan(g, [0], pose, zero, np.array([3.0, 10.0]), np.array([0.0, 0.0]), model)
    np.testing.assert_allclose(g.window(0, 0, 0, 8, 1)[0][:6], [-1.0, -1.0, -1.0, 1.0, 0.0, 0.0])
