"""Matching many scans at once against one map (the final map), for ``refineScans``."""

import math

import numpy as np
from numba import njit, prange

from rbpf.filter import NULL_LIKELIHOOD
from rbpf.motion import wrap
from scanmatch.optimize import hill_climb
from scanmatch.score import Beams, Patches

# the default gate: a refined pose moves at most this far from its start (m, rad): the start is a pose the
# filter matched already (to centimetres); a climb that ends further has slid to another wall, not corrected
# the pose
GATE_XY = 0.3
GATE_THETA = 0.2
# what became of each scan (refine_batch's status)
MOVED, NO_BEAMS, FAILED, BEYOND_GATE = 0, 1, 2, 3


@njit(cache=True, parallel=True)
def refine_batch(grid, starts, batch, counts, kernel, sigma, lsigma, climb, min_score, patches, gate_xy, gate_theta):
    """Hill climb each scan q (``batch``: :data:`scanmatch.score.Beams` with a row a scan, mounts (S, 3) and
    beams bx[q, :counts[q]], ...) from starts[q] on one map; keep the start when the match fails or moves
    further than ``gate_xy`` m / ``gate_theta`` rad (the defaults: GATE_XY, GATE_THETA). The scans run in
    ``patches.occ.shape[0]`` interleaved groups, each with its own patch slot
    (:func:`scanmatch.score.patch_workspace`).

    Returns (the poses, each scan's status (MOVED, NO_BEAMS, FAILED, BEYOND_GATE), each climb's move from its
    start: (S, 2) distance m and |turn| rad)."""
    mounts, bx, by, fx, fy = batch
    occ, mean, org = patches
    s = starts.shape[0]
    out = starts.copy()
    status = np.full(s, NO_BEAMS, dtype=np.int8)
    moves = np.zeros((s, 2))
    slots = occ.shape[0]
    for g in prange(slots):
        for q in range(g, s, slots):
            n = counts[q]
            if n == 0:
                continue
            beams = Beams(mounts[q], bx[q, :n], by[q, :n], fx[q, :n], fy[q, :n])
            x, y, t, sc, _ = hill_climb(grid, starts[q, 0], starts[q, 1], starts[q, 2], beams, kernel, sigma, lsigma,
                                        NULL_LIKELIHOOD, climb, Patches(occ[g], mean[g], org[g]))
            d = math.hypot(x - starts[q, 0], y - starts[q, 1])
            dt = abs(wrap(t - starts[q, 2]))
            moves[q, 0] = d
            moves[q, 1] = dt
            if not sc > min_score:
                status[q] = FAILED
            elif d < gate_xy and dt < gate_theta:
                status[q] = MOVED
                out[q, 0] = x
                out[q, 1] = y
                out[q, 2] = wrap(t)
            else:
                status[q] = BEYOND_GATE
    return out, status, moves
