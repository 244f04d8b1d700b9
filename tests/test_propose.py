"""The improved proposal (rbpf.filter._propose) against its written-out twin, and what its weight and sample
must be: the mean and covariance of the sampled poses are the grid's weighted moments, a failed match keeps
the motion sample, and the gate turns a mode the motion model rules out into a failed match."""

import numpy as np
import pytest

from rbpf import motion
from rbpf.config import Config
from rbpf.filter import NULL_LIKELIHOOD, _propose, proposal_offsets
from reference import propose_ref
from scanmatch.score import Beams, used_beams
from scanmatch.tiles import Grid
from helpers import RES, dense_cells, map_of, scan_at

NOISE = (0.1, 0.2, 0.1, 0.2)
OCC_THR = 0.1
TRUTH = np.array([6.0, 2.5, 0.1])


def _scene(n):
    """The map of three scans; n particles all reading it, their previous poses, motion samples and modes
    near the truth, and the beams of the scan taken at the truth (an off-centre mount)."""
    g = map_of([(3.0, 2.5, 0.0), (5.0, 2.6, 0.3), (8.0, 2.4, -0.2)])
    r, a = scan_at(TRUTH)
    mount = np.array([0.2, -0.1, 0.05])
    beams = Beams(mount, *used_beams(r, a, 30.0, 29.0, 0, RES))
    v = g.view(0)
    maps = Grid(v.pool, v.st, np.repeat(g.tables, n, axis=0), v.tox, v.toy, v.shift, v.res)
    rng = np.random.default_rng(21)
    inc = np.tile([0.4, 0.02, 0.05], (n, 1))                     # forward, left, turn (the local model)
    prev = np.empty((n, 3))
    for k in range(n):                                          # poses the increment takes to about the truth
        c, s = np.cos(TRUTH[2] - 0.05), np.sin(TRUTH[2] - 0.05)
        prev[k] = TRUTH - (c * 0.4 - s * 0.02, s * 0.4 + c * 0.02, 0.05)
    moved = TRUTH + rng.normal(0, [0.03, 0.03, 0.01], (n, 3))
    mode = TRUTH + rng.normal(0, [0.005, 0.005, 0.002], (n, 3))
    return g, maps, beams, prev, moved, mode, inc, rng


def _run(maps, beams, prev, moved, mode, score, offsets, gauss, inc, min_score=0.0, gate=8.0):
    noise = motion.noise(*NOISE, motion.LOCAL)
    return _propose(maps, prev, moved, mode, score, offsets, gauss, inc, noise, beams,
                    (float(min_score), float(gate), 1, 0.05, 0.075))


def _density(inc):
    noise = motion.noise(*NOISE, motion.LOCAL)
    return lambda p, q: motion.log_density(p[0], p[1], p[2], q[0], q[1], q[2], tuple(inc), noise)


@pytest.mark.parametrize("spread", [1.0, 5.0])
def test_propose_equals_its_twin(spread):
    """Every particle, matched or not (a score at or below minimumScore fails), on the proposal's own grid and
    one five times as wide: the same new pose, log-weight increment and verdict as the twin."""
    n = 6
    g, maps, beams, prev, moved, mode, inc, rng = _scene(n)
    cells = dense_cells(g)
    offsets = proposal_offsets(Config()) * spread
    gauss = rng.standard_normal((n, 3))
    score = np.array([50.0, 40.0, 0.0, 60.0, -1.0, 55.0])       # particles 2 and 4 fail the match
    new, dlogw, ok = _run(maps, beams, prev, moved, mode, score, offsets, gauss, inc)
    assert ok.tolist() == [True, True, False, True, False, True]
    for k in range(n):
        want, wlog, wok = propose_ref(cells, RES, prev[k], moved[k], mode[k], score[k], offsets, gauss[k],
                                      inc[k], _density(inc[k]), beams,
                                      (0.0, 8.0, 1, 0.05, 0.075, OCC_THR, NULL_LIKELIHOOD))
        assert ok[k] == wok
        np.testing.assert_allclose(new[k], want, rtol=0, atol=1e-9)
        assert dlogw[k] == pytest.approx(wlog, rel=1e-9, abs=1e-9)


def test_proposal_samples_have_the_grid_moments():
    """Many draws for one particle: the samples' mean and covariance are the Gaussian fitted to the grid,
    the mode plus the weighted mean offset and the weighted covariance of the offsets."""
    n = 4000
    g, maps, beams, prev, moved, mode, inc, rng = _scene(n)
    cells = dense_cells(g)
    offsets = proposal_offsets(Config()) * 3.0
    mode[:] = mode[0]
    prev[:] = prev[0]
    new, _, ok = _run(maps, beams, prev, moved, mode, np.full(n, 50.0), offsets, rng.standard_normal((n, 3)), inc)
    assert ok.all()
    # the grid's weights, from the twin's pieces: a zero draw lands on the mean
    mean0, _, _ = propose_ref(cells, RES, prev[0], moved[0], mode[0], 50.0, offsets, np.zeros(3), inc[0],
                              _density(inc[0]), beams, (0.0, 8.0, 1, 0.05, 0.075, OCC_THR, NULL_LIKELIHOOD))
    cols = [propose_ref(cells, RES, prev[0], moved[0], mode[0], 50.0, offsets, e, inc[0], _density(inc[0]), beams,
                        (0.0, 8.0, 1, 0.05, 0.075, OCC_THR, NULL_LIKELIHOOD))[0] - mean0 for e in np.eye(3)]
    chol = np.array(cols).T                                      # the twin's Cholesky factor, column by column
    cov = chol @ chol.T
    np.testing.assert_allclose(new.mean(axis=0), mean0, atol=4 * np.sqrt(np.diag(cov) / n).max())
    # a sample covariance's element (i, j) has standard error sqrt((c_ii c_jj + c_ij^2) / n): within 4 of them
    se = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov ** 2) / n)
    assert (np.abs(np.cov(new.T) - cov) < 4 * se).all(), (np.cov(new.T), cov)


def test_failed_match_keeps_the_motion_sample_weighted_by_its_likelihood():
    n = 3
    g, maps, beams, prev, moved, mode, inc, rng = _scene(n)
    offsets = proposal_offsets(Config())
    new, dlogw, ok = _run(maps, beams, prev, moved, mode, np.full(n, 5.0), offsets, rng.standard_normal((n, 3)),
                          inc, min_score=10.0)
    assert not ok.any()
    np.testing.assert_array_equal(new, moved)
    from scanmatch.score import score_pose

    for k in range(n):
        assert dlogw[k] == score_pose(g.view(0), *moved[k], beams, 1, 0.05, 0.075, NULL_LIKELIHOOD)[1]


def test_gate_fails_a_mode_the_motion_model_rules_out():
    """A mode 1 m away from where the increment takes the particle is a failed match with the gate on
    (matchGate sigmas), and a match with it off (0)."""
    n = 2
    g, maps, beams, prev, moved, mode, inc, rng = _scene(n)
    mode[1] = mode[1] + (1.0, 0.0, 0.0)
    offsets = proposal_offsets(Config())
    gauss = rng.standard_normal((n, 3))
    _, _, ok = _run(maps, beams, prev, moved, mode, np.full(n, 50.0), offsets, gauss, inc, gate=8.0)
    assert ok.tolist() == [True, False]
    _, _, ok = _run(maps, beams, prev, moved, mode, np.full(n, 50.0), offsets, gauss, inc, gate=0.0)
    assert ok.tolist() == [True, True]
