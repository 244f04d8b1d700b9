"""Matching many scans at once against one map (the final map), for ``refineScans``."""

import math

from numba import njit, prange

from rbpf.filter import NULL_LIKELIHOOD
from scanmatch.optimize import hill_climb


@njit(cache=True, parallel=True)
def refine_batch(pool, st, table, tox, toy, shift, res, starts, mounts, bx, by, fx, fy, counts, kernel, sigma,
                 lsigma, lstep, astep, iterations, min_score, coarse, occ, mean, org):
    """Hill climb each scan q (beams bx[q, :counts[q]], ...) from starts[q] on one map; keep the start when
    the match fails or moves further than 0.3 m / 0.2 rad. The scans run in ``occ.shape[0]`` interleaved
    groups, each with its own patch slot (:func:`scanmatch.score.patch_workspace`)."""
    s = starts.shape[0]
    out = starts.copy()
    slots = occ.shape[0]
    for g in prange(slots):
        for q in range(g, s, slots):
            n = counts[q]
            if n == 0:
                continue
            x, y, t, sc, _ = hill_climb(pool, st, table, tox, toy, shift, res, starts[q, 0], starts[q, 1],
                                        starts[q, 2], mounts[q], bx[q, :n], by[q, :n], fx[q, :n], fy[q, :n], kernel,
                                        sigma, lsigma, NULL_LIKELIHOOD, lstep, astep, iterations, coarse,
                                        occ[g], mean[g], org[g])
            dt = (t - starts[q, 2] + math.pi) % (2.0 * math.pi) - math.pi
            if sc > min_score and math.hypot(x - starts[q, 0], y - starts[q, 1]) < 0.3 and abs(dt) < 0.2:
                out[q, 0] = x
                out[q, 1] = y
                out[q, 2] = (t + math.pi) % (2.0 * math.pi) - math.pi
    return out
