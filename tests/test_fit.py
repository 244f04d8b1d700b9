"""The fit that can replace the hill climb's sharp rounds (``fitIterations``), against references."""

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from reference import matches_ref
from scanmatch.optimize import fit_mode, fit_pass, hill_climb
from scanmatch.score import Beams, score_pose, used_beams
from helpers import RES, climb, dense_cells, grid0, map_of, scan_at, slot

SIGMA = 0.05
OCC_THR = 0.1   # GridSet's default, as the mapper keeps the cell states
MOUNT = np.array([0.2, -0.1, 0.05])
WALLS = [(3.0, 2.5, 0.0), (5.0, 2.6, 0.3), (8.0, 2.4, -0.2), (6.0, 3.0, 0.5)]
TRUTH = np.array([6.0, 2.5, 0.1])


def _scene():
    """The simulated map of WALLS and the beams of the scan taken at TRUTH."""
    g = map_of(WALLS)
    r, a = scan_at(TRUTH)
    return g, used_beams(r, a, 30.0, 29.0, 0, RES)


def _end_points(q, mount, bx, by):
    x, y, t = q
    lx = x + math.cos(t) * mount[0] - math.sin(t) * mount[1]
    ly = y + math.sin(t) * mount[0] + math.cos(t) * mount[1]
    lt = t + mount[2]
    return lx + np.cos(lt) * bx - np.sin(lt) * by, ly + np.sin(lt) * bx + np.cos(lt) * by


def test_fit_pass_gives_the_score_and_the_weighted_least_squares_motion():
    """One pass at a pose: the score is score_pose's to the bit, the beams matched are the reference's, and
    the pose returned minimises sum w |e - m|^2 over robot poses, with each beam's end point e, its nearest
    mean hit point m and weight w = exp(-d^2 / (2 sigma^2)) held as the reference finds them at the start
    (the minimum found numerically by scipy's least_squares)."""

    g, (bx, by, fx, fy) = _scene()
    cells = dense_cells(g)   # the map's cells read out one by one, as tests/test_score.py compares them
    beams = Beams(MOUNT, bx, by, fx, fy)
    rng = np.random.default_rng(3)
    for _ in range(8):
        p = TRUTH + rng.normal(0, [0.02, 0.02, 0.01])
        sc, nf, nx, ny, nt = fit_pass(grid0(g), p[0], p[1], p[2], beams, 1, SIGMA, slot(0), False)
        assert sc == score_pose(grid0(g), p[0], p[1], p[2], beams, 1, SIGMA, 0.075, -0.5)[0]
        ms = matches_ref(cells, RES, p, MOUNT, bx, by, fx, fy, 1, OCC_THR)
        used = np.array([m is not None for m in ms])
        assert nf == used.sum() > 20
        tgt = np.array([(m[2], m[3]) for m in ms if m is not None])
        w = np.exp(-np.array([m[4] for m in ms if m is not None]) / (2 * SIGMA ** 2))

        def resid(q):
            ex, ey = _end_points(q, MOUNT, bx[used], by[used])
            return np.concatenate([np.sqrt(w) * (ex - tgt[:, 0]), np.sqrt(w) * (ey - tgt[:, 1])])

        ref = least_squares(resid, p, xtol=1e-14, ftol=1e-14, gtol=1e-14).x
        np.testing.assert_allclose([nx, ny], ref[:2], atol=1e-7)
        assert abs(nt - ref[2]) < 1e-7


def test_fit_from_patches_equals_fit_from_the_map():
    """The fit reading its cells from patches ends where the same fit reading the map ends, bit for bit."""
    g, (bx, by, fx, fy) = _scene()
    rng = np.random.default_rng(5)
    for _ in range(10):
        s = TRUTH + rng.normal(0, [0.03, 0.03, 0.02])
        args = (grid0(g), s[0], s[1], s[2], Beams(MOUNT, bx, by, fx, fy), 1, SIGMA, 10)
        assert fit_mode(*args, slot(bx.size)) == fit_mode(*args, slot(0))


def test_fit_never_lowers_the_score_and_returns_the_score_at_its_pose():
    g, (bx, by, fx, fy) = _scene()
    beams = Beams(np.zeros(3), bx, by, fx, fy)
    rng = np.random.default_rng(7)
    for _ in range(10):
        s = TRUTH + rng.normal(0, [0.03, 0.03, 0.02])
        x, y, t, sc, passes = fit_mode(grid0(g), s[0], s[1], s[2], beams, 1, SIGMA, 10, slot(bx.size))
        start = score_pose(grid0(g), s[0], s[1], s[2], beams, 1, SIGMA, 0.075, -0.5)[0]
        assert sc >= start
        assert 1 <= passes <= 11
        assert sc == score_pose(grid0(g), x, y, t, beams, 1, SIGMA, 0.075, -0.5)[0]


@pytest.mark.parametrize("offset", [(0.12, -0.08, 0.04), (-0.15, 0.1, -0.05), (0.05, 0.15, 0.0)])
def test_climb_with_the_fit_recovers_a_known_offset_in_fewer_evaluations(offset):
    """The smoothed rounds and then the fit find the true pose from 10-18 cm and 0-3 degrees off, as the whole
    climb does (tests/test_score.py), in fewer evaluations."""
    g, (bx, by, fx, fy) = _scene()
    start = TRUTH + offset
    beams = Beams(np.zeros(3), bx, by, fx, fy)
    args = (grid0(g), start[0], start[1], start[2], beams, 1, SIGMA, 0.075, -0.5)
    x, y, t, s, evals = hill_climb(*args, climb(0.05, 0.05, 5, 1, 10), slot(bx.size))
    assert np.hypot(x - TRUTH[0], y - TRUTH[1]) < 0.02
    assert abs(t - TRUTH[2]) < 0.01
    assert s == score_pose(grid0(g), x, y, t, beams, 1, SIGMA, 0.075, -0.5)[0]
    assert evals < hill_climb(*args, climb(0.05, 0.05, 5, 1, 0), slot(bx.size))[4]

