"""Matching many scans at once against one map (the final map), for ``refineScans``."""

import math

from numba import njit, prange

from rbpf.filter import NULL_LIKELIHOOD
from rbpf.motion import wrap
from scanmatch.optimize import hill_climb
from scanmatch.score import Beams, Patches


@njit(cache=True, parallel=True)
def refine_batch(grid, starts, batch, counts, kernel, sigma, lsigma, climb, min_score, patches):
    """Hill climb each scan q (``batch``: :data:`scanmatch.score.Beams` with a row a scan, mounts (S, 3) and
    beams bx[q, :counts[q]], ...) from starts[q] on one map; keep the start when the match fails or moves
    further than 0.3 m / 0.2 rad. The scans run in ``patches.occ.shape[0]`` interleaved groups, each with its
    own patch slot (:func:`scanmatch.score.patch_workspace`)."""
    mounts, bx, by, fx, fy = batch
    occ, mean, org = patches
    s = starts.shape[0]
    out = starts.copy()
    slots = occ.shape[0]
    for g in prange(slots):
        for q in range(g, s, slots):
            n = counts[q]
            if n == 0:
                continue
            beams = Beams(mounts[q], bx[q, :n], by[q, :n], fx[q, :n], fy[q, :n])
            x, y, t, sc, _ = hill_climb(grid, starts[q, 0], starts[q, 1], starts[q, 2], beams, kernel, sigma, lsigma,
                                        NULL_LIKELIHOOD, climb, Patches(occ[g], mean[g], org[g]))
            dt = wrap(t - starts[q, 2])
            if sc > min_score and math.hypot(x - starts[q, 0], y - starts[q, 1]) < 0.3 and abs(dt) < 0.2:
                out[q, 0] = x
                out[q, 1] = y
                out[q, 2] = wrap(t)
    return out
