import math

import numpy as np
import pytest

from reference import matches_ref, score_ref
from scanmatch.optimize import hill_climb
from scanmatch.score import Beams, loglik_offsets_paired, read_patches, score_pose, scores_patched, used_beams
from helpers import RES, climb, dense_cells, grid0, map_of, scan_at, slot


def test_score_matches_reference():

    g = map_of([(3.0, 2.5, 0.0), (5.0, 2.6, 0.3), (8.0, 2.4, -0.2)])
    cells = dense_cells(g)   # the same cells, read out one by one (the mapper has its own reference test)
    rng = np.random.default_rng(0)
    r, a = scan_at((6.0, 2.5, 0.1))
    bx, by, fx, fy = used_beams(r, a, 30.0, 29.0, 0, RES)
    for _ in range(20):
        p = np.array([6.0, 2.5, 0.1]) + rng.normal(0, [0.05, 0.05, 0.03])
        got = score_pose(grid0(g), p[0], p[1], p[2], Beams(np.zeros(3), bx, by, fx, fy), 1, 0.05, 0.075, -0.5)
        ref = score_ref(cells, RES, p, np.zeros(3), bx, by, fx, fy, 1, 0.1, 0.05, 0.075, -0.5)
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("coarse", [1, 4])
@pytest.mark.parametrize("offset", [(0.12, -0.08, 0.04), (-0.15, 0.1, -0.05), (0.05, 0.15, 0.0)])
def test_hill_climb_recovers_a_known_offset(offset, coarse):
    """The climb, with every beam or one in ``coarse`` while the score is smoothed, finds the true pose from
    10-18 cm and 0-3 degrees off."""
    g = map_of([(3.0, 2.5, 0.0), (5.0, 2.6, 0.3), (8.0, 2.4, -0.2), (6.0, 3.0, 0.5)])
    truth = np.array([6.0, 2.5, 0.1])
    r, a = scan_at(truth)
    bx, by, fx, fy = used_beams(r, a, 30.0, 29.0, 0, RES)
    start = truth + offset
    x, y, t, s, _ = hill_climb(grid0(g), start[0], start[1], start[2], Beams(np.zeros(3), bx, by, fx, fy), 1, 0.05,
                               0.075, -0.5, climb(0.05, 0.05, 5, coarse), slot(bx.size))
    assert np.hypot(x - truth[0], y - truth[1]) < 0.02
    assert abs(t - truth[2]) < 0.01
    # the score returned is the full scan's, at the sharp sigma, at the pose returned
    full = score_pose(grid0(g), x, y, t, Beams(np.zeros(3), bx, by, fx, fy), 1, 0.05, 0.075, -0.5)[0]
    assert s == full


def test_coarse_climb_equals_full_climb_when_nothing_is_smoothed():
    """With the first step already at the sharp score (sigma >= 3 lstep), ``coarse`` changes nothing."""
    g = map_of([(3.0, 2.5, 0.0), (5.0, 2.6, 0.3), (8.0, 2.4, -0.2)])
    truth = np.array([6.0, 2.5, 0.1])
    r, a = scan_at(truth)
    bx, by, fx, fy = used_beams(r, a, 30.0, 29.0, 0, RES)
    s = truth + (0.03, -0.02, 0.01)
    args = (grid0(g), s[0], s[1], s[2], Beams(np.zeros(3), bx, by, fx, fy), 1, 0.05, 0.075, -0.5)
    assert (hill_climb(*args, climb(0.0125, 0.0125, 3, 1), slot(bx.size))
            == hill_climb(*args, climb(0.0125, 0.0125, 3, 4), slot(bx.size)))


@pytest.mark.parametrize("coarse", [1, 4])
def test_climb_from_patches_equals_climb_from_the_map(coarse):
    """The climb's sharp rounds scored from patches end where the same climb reading the map ends, with the
    same score and the same number of evaluations, from starts near and far."""
    g = map_of([(3.0, 2.5, 0.0), (5.0, 2.6, 0.3), (8.0, 2.4, -0.2), (6.0, 3.0, 0.5)])
    truth = np.array([6.0, 2.5, 0.1])
    r, a = scan_at(truth)
    bx, by, fx, fy = used_beams(r, a, 30.0, 29.0, 0, RES)
    rng = np.random.default_rng(11)
    for _ in range(12):
        s = truth + rng.normal(0, [0.08, 0.08, 0.05])
        args = (grid0(g), s[0], s[1], s[2], Beams(np.array([0.1, 0.0, 0.02]), bx, by, fx, fy), 1, 0.05, 0.075, -0.5,
                climb(0.05, 0.05, 5, coarse))
        assert hill_climb(*args, slot(bx.size)) == hill_climb(*args, slot(0))


def test_score_from_patches_equals_score_pose_to_the_bit():
    """Scored from the patches read at one pose, poses around it (end points inside their patches, and poses
    far enough that many beams fall back on the map), several at once, give score_pose's score exactly."""
    g = map_of([(3.0, 2.5, 0.0), (5.0, 2.6, 0.3), (8.0, 2.4, -0.2)])
    r, a = scan_at((6.0, 2.5, 0.1))
    bx, by, fx, fy = used_beams(r, a, 30.0, 29.0, 0, RES)
    mount = np.array([0.2, -0.1, 0.05])
    patches = slot(bx.size)
    beams = Beams(mount, bx, by, fx, fy)
    c = np.array([6.0, 2.5, 0.1]) + (0.012, -0.007, 0.004)
    read_patches(grid0(g), c[0], c[1], c[2], beams, patches)
    assert (patches.occ == 2).any() and (patches.occ == 0).any()
    rng = np.random.default_rng(7)
    for scale in (0.01, 0.3):
        for n in (1, 5, 6):
            poses = c + rng.normal(0, [scale, scale, scale / 3], (n, 3))
            got = np.empty(n)
            scores_patched(grid0(g), poses, n, beams, 1, 0.05, patches, np.empty((n, 4)), got)
            want = [score_pose(grid0(g), p[0], p[1], p[2], beams, 1, 0.05, 0.075, -0.5)[0] for p in poses]
            assert got.tolist() == want


def test_used_beams_rules():
    r = np.array([1.0, np.nan, 0.0, -1.0, 40.0, 29.5, 5.0, np.inf])
    a = np.zeros(r.size)
    bx, by, fx, fy = used_beams(r, a, 30.0, 29.0, 0, RES)
    np.testing.assert_allclose(bx, [1.0, 5.0])
    bx, *_ = used_beams(np.arange(1.0, 11.0), np.zeros(10), 30.0, 29.0, 2, 0.05)
    np.testing.assert_allclose(bx, [3.0, 6.0, 9.0])


def _proposal_scene(spread):
    """A map of three scans, the beams of a scan between them, the proposal's grid of offsets times
    ``spread`` and an off-centre laser mount."""
    from rbpf.config import Config
    from rbpf.filter import proposal_offsets

    g = map_of([(3.0, 2.5, 0.0), (5.0, 2.6, 0.3), (8.0, 2.4, -0.2)])
    r, a = scan_at((6.0, 2.5, 0.1))
    return (g, used_beams(r, a, 30.0, 29.0, 0, RES), proposal_offsets(Config()) * spread,
            np.array([0.2, -0.1, 0.05]))


@pytest.mark.parametrize("spread", [1.0, 10.0])
def test_loglik_offsets_paired_hold_the_pairs_of_the_mode(spread):
    """The proposal's grid with the pairs held: at every pose of the grid, -sum |e - m|^2 / lsigma over the
    beams the reference pairs at the centre pose (e at the grid pose, m the mean hit point found at the
    centre), plus null_lik / lsigma for each beam unpaired there; at the centre itself, score_pose's
    log-likelihood. The grid as the proposal has it, and 10 times as wide (the closed form is exact at any
    offset, not only to first order)."""

    g, (bx, by, fx, fy), offsets, mount = _proposal_scene(spread)
    cells = dense_cells(g)
    rng = np.random.default_rng(7)
    for _ in range(6):
        p = np.array([6.0, 2.5, 0.1]) + rng.normal(0, [0.03, 0.03, 0.02])
        got = np.empty(offsets.shape[0])
        loglik_offsets_paired(grid0(g), p[0], p[1], p[2], offsets, Beams(mount, bx, by, fx, fy), 1, 0.075, -0.5, got)
        ms = matches_ref(cells, RES, p, mount, bx, by, fx, fy, 1, 0.1)
        used = np.array([m is not None for m in ms])
        assert used.sum() > 20 and (~used).sum() > 0
        tgt = np.array([(m[2], m[3]) for m in ms if m is not None])
        for j, o in enumerate(offsets):
            x, y, t = p + o
            lx = x + math.cos(t) * mount[0] - math.sin(t) * mount[1]
            ly = y + math.sin(t) * mount[0] + math.cos(t) * mount[1]
            lt = t + mount[2]
            ex = lx + np.cos(lt) * bx[used] - np.sin(lt) * by[used]
            ey = ly + np.sin(lt) * bx[used] + np.cos(lt) * by[used]
            want = -((ex - tgt[:, 0]) ** 2 + (ey - tgt[:, 1]) ** 2).sum() / 0.075 + (~used).sum() * -0.5 / 0.075
            assert got[j] == pytest.approx(want, rel=1e-9, abs=1e-9)
        centre = int(np.flatnonzero((offsets == 0).all(axis=1))[0])
        ll = score_pose(grid0(g), p[0], p[1], p[2], Beams(mount, bx, by, fx, fy), 1, 0.05, 0.075, -0.5)[1]
        assert got[centre] == pytest.approx(ll, rel=1e-12, abs=1e-12)
