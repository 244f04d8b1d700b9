"""The best few poses of a scan anywhere in a map: branch and bound over the whole map (the search of
:mod:`scanmatch.correlative`) keeping the ``k`` best leaves that are apart from each other, for global
localization, where one scan seldom tells one place from the others that look like it.

A leaf closer than ``sep`` cells (and ``sep_angles`` angle steps) to a kept one of a higher score is the same
place and is dropped; one that beats a kept neighbour takes its slot. A block is pruned when its bound does
not beat the lowest kept score (once ``k`` are kept): the result is the ``k`` best places, each at its best
leaf, on the map's cells and angle steps.

Plain arrays in and out; nothing here knows the filter.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from scanmatch.correlative import Pyramid, geometry, push_children, search_start


@njit(cache=True)
def _keep(ks, ka, ki, kj, n, s, a, di, dj, sep, sep_a, nangles):
    """Offer leaf (s, a, di, dj) to the kept set (n of them, each apart from the others); returns the new
    count. A leaf near a kept one that scores at least as much is dropped; otherwise it replaces every kept
    one near it (they are the same place), or takes a free slot, or the lowest one's."""
    for q in range(n):
        da = abs(ka[q] - a)
        da = min(da, nangles - da)
        if abs(ki[q] - di) <= sep and abs(kj[q] - dj) <= sep and da <= sep_a and ks[q] >= s:
            return n
    q = 0
    while q < n:           # the kept ones near it, all lower: removed
        da = abs(ka[q] - a)
        da = min(da, nangles - da)
        if abs(ki[q] - di) <= sep and abs(kj[q] - dj) <= sep and da <= sep_a:
            n -= 1
            ks[q], ka[q], ki[q], kj[q] = ks[n], ka[n], ki[n], kj[n]
            ks[n] = -1.0
            continue
        q += 1
    if n < ks.shape[0]:
        ks[n], ka[n], ki[n], kj[n] = s, a, di, dj
        return n + 1
    lo = np.argmin(ks)
    if s > ks[lo]:
        ks[lo], ka[lo], ki[lo], kj[lo] = s, a, di, dj
    return n


@njit(cache=True)
def top_poses(levels, geo, pts, guess, window, min_score, k, sep, sep_a):
    """The ``k`` best separated poses of points ``pts`` (2, P) in the map of ``levels`` within ``window``
    (half-widths: cells of translation, angle steps; angle step; the coarsest level) of ``guess``. Returns
    (poses (n, 3), scores (n,)), best first, n <= k."""
    res = geo[2]
    wc = int(window[0])
    na = int(window[1])
    da = window[2]
    nangles = 2 * na + 1
    cis, cjs, st_l, st_a, st_i, st_j, st_s, sp = search_start(levels, geo, pts, guess, window, min_score)
    ks = np.full(k, -1.0)
    ka = np.zeros(k, dtype=np.int64)
    ki = np.zeros(k, dtype=np.int64)
    kj = np.zeros(k, dtype=np.int64)
    kept = 0
    stack = (st_l, st_a, st_i, st_j, st_s)
    work = (np.empty(4), np.empty(4, dtype=np.int64), np.empty(4, dtype=np.int64))
    while sp > 0:
        sp -= 1
        lv, a, di, dj, s = st_l[sp], st_a[sp], st_i[sp], st_j[sp], st_s[sp]
        bar = min_score if kept < k else ks[:kept].min()
        if s <= bar:
            continue
        if lv == 0:
            if -wc <= di <= wc and -wc <= dj <= wc:
                kept = _keep(ks, ka, ki, kj, kept, s, a, di, dj, sep, sep_a, nangles)
            continue
        sp = push_children(levels, lv, a, di, dj, (cis, cjs), bar, wc, stack, work, sp)
    order = np.argsort(-ks[:kept])
    poses = np.empty((kept, 3))
    scores = np.empty(kept)
    for r in range(kept):
        q = order[r]
        poses[r, 0] = guess[0] + kj[q] * res
        poses[r, 1] = guess[1] + ki[q] * res
        poses[r, 2] = guess[2] + (ka[q] - na) * da
        scores[r] = ks[q]
    return poses, scores


def best_places(pyr: Pyramid, pts: np.ndarray, k: int, min_score: float = 0.1, sep_m: float = 1.0,
                sep_rad: float = 0.5):
    """(poses (n, 3), scores (n,)): the ``k`` best places of ``pts`` (P, 2, the scan's points in the robot
    frame) anywhere in the pyramid's map at any heading, at least ``sep_m`` or ``sep_rad`` apart."""
    p = np.ascontiguousarray(np.asarray(pts, dtype=np.float64).T)
    h, w = pyr.levels.shape[1:]
    res = pyr.res
    centre = np.array([pyr.x0 + 0.5 * w * res, pyr.y0 + 0.5 * h * res, 0.0])
    reach = max(float(np.hypot(p[0], p[1]).max()), res)
    da = res / reach
    cells = int(math.ceil(0.5 * max(h, w)))
    top = max(0, min(pyr.levels.shape[0] - 1, int(math.floor(math.log2(max(cells / 2.0, 1.0))))))
    window = np.array([cells, math.ceil(math.pi / da), da, top])
    return top_poses(pyr.levels, geometry(pyr), p, centre, window, float(min_score), int(k),
                     int(math.ceil(sep_m / res)), int(math.ceil(sep_rad / da)))
