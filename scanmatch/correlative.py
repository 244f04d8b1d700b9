"""Correlative scan matching over a wide window by branch and bound (Olson 2009; the search of Hess et al.
2016): the pose of a point set in a local map, exact on the map's cell grid and angle steps.

The map is a likelihood grid (each cell exp(-d^2 / 2 sigma^2), d the distance to the nearest map point) and
a pyramid of it: level k holds, at cell (i, j), the maximum of level 0 over the 2^k x 2^k block starting
there. A candidate of level k (an angle and a block of 2^k x 2^k translations) then scores the mean, over the
points, of level k at the points' cells shifted by the block's first translation: an upper bound of every
translation in the block. Depth-first search from the coarsest level, children best first, pruning every
block whose bound does not beat the best leaf found: the result is the best leaf of the whole window.

Plain arrays in and out; nothing here knows the filter.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy import ndimage


class Pyramid(NamedTuple):
    """A likelihood grid and its block maxima, in 1/255: ``levels[k, i, j]`` (row i = y) for k = 0..L; cell
    (i, j) of every level covers world ``(x0 + j res, y0 + i res)``."""
    levels: np.ndarray   # (L + 1, H, W) uint8
    x0: float
    y0: float
    res: float


def build_pyramid(points: np.ndarray, res: float, sigma: float, depth: int) -> Pyramid:
    """The pyramid of the likelihood grid of ``points`` (M, 2), world metres; ``depth`` levels above the
    grid (blocks of up to 2^depth cells a side)."""
    pts = np.asarray(points, dtype=np.float64)
    margin = int(math.ceil(3.0 * sigma / res)) + 1
    lo = np.floor(pts.min(axis=0) / res).astype(np.int64) - margin
    hi = np.floor(pts.max(axis=0) / res).astype(np.int64) + margin
    w = int(hi[0] - lo[0] + 1)
    h = int(hi[1] - lo[1] + 1)
    ij = np.floor(pts / res).astype(np.int64) - lo
    levels = np.empty((depth + 1, h, w), dtype=np.uint8)
    kernel = _kernel(res, sigma)
    r = kernel.shape[0] // 2
    hit = np.zeros((h, w), dtype=bool)
    hit[ij[:, 1], ij[:, 0]] = True
    ci, cj = np.nonzero(hit)
    if ci.shape[0] * kernel.size <= 32 * h * w:
        levels[0] = 0
        _stamp(ci, cj, kernel, r, levels[0])
    else:        # points so dense that the distance transform of the whole grid is cheaper; the same values
        levels[0] = _likelihood(ndimage.distance_transform_edt(~hit) * res, sigma)
    for k in range(1, depth + 1):
        _max_blocks(levels[k - 1], 1 << (k - 1), levels[k])
    return Pyramid(levels, float(lo[0] * res), float(lo[1] * res), float(res))


def _likelihood(d, sigma):
    """The grid's values, in 1/255, at distances ``d`` (metres) from the nearest point."""
    return np.round(255.0 * np.exp(-0.5 * (d / sigma) ** 2)).astype(np.uint8)


@functools.lru_cache(maxsize=8)
def _kernel(res, sigma):
    """The values of the cells round a point, (2r + 1) x (2r + 1), r the first whole number of cells at which
    the value is 0: no cell farther from every point than r cells (in x or in y) has a value above 0."""
    r = 1
    while _likelihood(np.array([r * res]), sigma)[0] > 0:
        r += 1
    k = np.arange(-r, r + 1, dtype=np.int64)
    kernel = _likelihood(np.sqrt((k[:, None] ** 2 + k[None, :] ** 2).astype(np.float64)) * res, sigma)
    kernel.flags.writeable = False          # one array for every grid of these res and sigma
    return kernel


@njit(cache=True)
def _stamp(ci, cj, kernel, r, out):
    """out = the maximum over the point cells (ci, cj) of ``kernel`` centred on each: the value at the nearest
    point's distance, as the value falls with the distance (the distance transform's grid, cell for cell)."""
    h, w = out.shape
    for p in range(ci.shape[0]):
        i0, j0 = ci[p] - r, cj[p] - r
        for a in range(max(0, -i0), min(2 * r + 1, h - i0)):
            for b in range(max(0, -j0), min(2 * r + 1, w - j0)):
                v = kernel[a, b]
                if v > out[i0 + a, j0 + b]:
                    out[i0 + a, j0 + b] = v


@njit(cache=True)
def _max_blocks(src, s, out):
    """out[i, j] = max of src over the 2 x 2 blocks of step s from (i, j) (zero past the edge)."""
    h, w = src.shape
    for i in range(h):
        for j in range(w):
            m = src[i, j]
            if j + s < w and src[i, j + s] > m:
                m = src[i, j + s]
            if i + s < h:
                if src[i + s, j] > m:
                    m = src[i + s, j]
                if j + s < w and src[i + s, j + s] > m:
                    m = src[i + s, j + s]
            out[i, j] = m


@njit(cache=True)
def _block_score(level, size, ci, cj, di, dj):
    """Mean over the points (their cells ci, cj at zero shift) of ``level`` (blocks of ``size`` cells)
    shifted by (di, dj) cells. A block that starts below the grid and reaches into it reads the block at the
    grid's edge, which holds it: still an upper bound."""
    h, w = level.shape
    total = 0
    for p in range(ci.shape[0]):
        i = ci[p] + di
        j = cj[p] + dj
        if i < 0 and i + size > 0:
            i = 0
        if j < 0 and j + size > 0:
            j = 0
        if 0 <= i < h and 0 <= j < w:
            total += level[i, j]
    return total / (255.0 * max(ci.shape[0], 1))


@njit(cache=True)
def _point_cells(px, py, c, s, x, y, x0, y0, res, ci, cj):
    for p in range(px.shape[0]):
        wx = x + c * px[p] - s * py[p]
        wy = y + s * px[p] + c * py[p]
        cj[p] = int(math.floor((wx - x0) / res))
        ci[p] = int(math.floor((wy - y0) / res))


@njit(cache=True)
def _top_candidates(level, step, nb, wc, cis, cjs):
    """The coarsest level's blocks (``step`` cells a side, nb x nb of them from -wc) at every angle of the
    points' cells ``cis``, ``cjs``: (bounds, angle, di, dj), a row a block."""
    m = cis.shape[0] * nb * nb
    sc = np.empty(m)
    ca = np.empty(m, dtype=np.int64)
    cdi = np.empty(m, dtype=np.int64)
    cdj = np.empty(m, dtype=np.int64)
    q = 0
    for a in range(cis.shape[0]):
        for bi in range(nb):
            for bj in range(nb):
                di = -wc + bi * step
                dj = -wc + bj * step
                sc[q] = _block_score(level, step, cis[a], cjs[a], di, dj)
                ca[q] = a
                cdi[q] = di
                cdj[q] = dj
                q += 1
    return sc, ca, cdi, cdj


@njit(cache=True)
def search_start(levels, geo, pts, guess, window, min_score):
    """The start of a search of :func:`branch_and_bound`'s form: each angle's cells of the points at the
    guess (cis, cjs: (angles, P)), and the stack (level, angle, di, dj, bound arrays and its size) holding the
    coarsest level's blocks that beat ``min_score``, the best on top."""
    x0, y0, res = geo[0], geo[1], geo[2]
    wc = int(window[0])
    na = int(window[1])
    da = window[2]
    top = min(int(window[3]), levels.shape[0] - 1)
    n = pts.shape[1]
    nangles = 2 * na + 1
    cis = np.empty((nangles, n), dtype=np.int64)
    cjs = np.empty((nangles, n), dtype=np.int64)
    for a in range(nangles):
        th = guess[2] + (a - na) * da
        _point_cells(pts[0], pts[1], math.cos(th), math.sin(th), guess[0], guess[1], x0, y0, res, cis[a], cjs[a])
    step = 1 << top
    nb = (2 * wc) // step + 1
    # the stack of candidates: (level, angle, di, dj, bound)
    cap = nangles * nb * nb + 64 * (top + 1)
    st_l = np.empty(cap, dtype=np.int64)
    st_a = np.empty(cap, dtype=np.int64)
    st_i = np.empty(cap, dtype=np.int64)
    st_j = np.empty(cap, dtype=np.int64)
    st_s = np.empty(cap)
    # the top level's candidates, pushed worst first so the best is popped first
    sc, ca, cdi, cdj = _top_candidates(levels[top], step, nb, wc, cis, cjs)
    order = np.argsort(sc)
    sp = 0
    for r in range(sc.shape[0]):
        o = order[r]
        if sc[o] > min_score:
            st_l[sp] = top
            st_a[sp] = ca[o]
            st_i[sp] = cdi[o]
            st_j[sp] = cdj[o]
            st_s[sp] = sc[o]
            sp += 1
    return cis, cjs, st_l, st_a, st_i, st_j, st_s, sp


@njit(cache=True)
def push_children(levels, lv, a, di, dj, cells, bar, wc, stack, work, sp):
    """Push the four children (level ``lv`` - 1) of block (lv, angle a, di, dj) whose bounds beat ``bar``
    and that start inside the window, the best last (popped first); ``cells``: (cis, cjs) of
    :func:`search_start`, ``stack``: its five arrays, ``work``: three arrays of 4 (float, int, int). Returns
    the stack's new size."""
    cis, cjs = cells
    st_l, st_a, st_i, st_j, st_s = stack
    csc, cdi4, cdj4 = work
    half = 1 << (lv - 1)
    k = 0
    for oi in range(2):
        for oj in range(2):
            cdi4[k] = di + oi * half
            cdj4[k] = dj + oj * half
            csc[k] = _block_score(levels[lv - 1], half, cis[a], cjs[a], cdi4[k], cdj4[k])
            k += 1
    co = np.argsort(csc)
    for r in range(4):
        o = co[r]
        if csc[o] > bar and cdi4[o] <= wc and cdj4[o] <= wc:
            st_l[sp] = lv - 1
            st_a[sp] = a
            st_i[sp] = cdi4[o]
            st_j[sp] = cdj4[o]
            st_s[sp] = csc[o]
            sp += 1
    return sp


@njit(cache=True)
def branch_and_bound(levels, geo, pts, guess, window, min_score):
    """The best pose of points ``pts`` (2, P) (their frame) in the map of ``levels`` within ``window``
    (half-widths: cells of translation, angle steps; angle step; the coarsest level used) of ``guess``
    (x, y, theta); ``geo`` = (x0, y0, res). Returns (x, y, theta, score); score -1 when nothing beats
    ``min_score``."""
    res = geo[2]
    wc = int(window[0])
    na = int(window[1])
    da = window[2]
    cis, cjs, st_l, st_a, st_i, st_j, st_s, sp = search_start(levels, geo, pts, guess, window, min_score)
    best = min_score
    bi_, bj_, ba = 0, 0, -1
    stack = (st_l, st_a, st_i, st_j, st_s)
    work = (np.empty(4), np.empty(4, dtype=np.int64), np.empty(4, dtype=np.int64))
    while sp > 0:
        sp -= 1
        lv, a, di, dj, s = st_l[sp], st_a[sp], st_i[sp], st_j[sp], st_s[sp]
        if s <= best:
            continue
        if lv == 0:
            if di >= -wc and di <= wc and dj >= -wc and dj <= wc:
                best = s
                bi_, bj_, ba = di, dj, a
            continue
        sp = push_children(levels, lv, a, di, dj, (cis, cjs), best, wc, stack, work, sp)
    if ba < 0:
        return guess[0], guess[1], guess[2], -1.0
    return guess[0] + bj_ * res, guess[1] + bi_ * res, guess[2] + (ba - na) * da, best


@njit(cache=True)
def score_at(level, geo, pts, x, y, th):
    """Mean likelihood of points ``pts`` (2, P) placed at pose (x, y, th) in grid ``level`` (one level of a
    pyramid, ``geo`` as in :func:`branch_and_bound`)."""
    n = pts.shape[1]
    ci = np.empty(n, dtype=np.int64)
    cj = np.empty(n, dtype=np.int64)
    _point_cells(pts[0], pts[1], math.cos(th), math.sin(th), x, y, geo[0], geo[1], geo[2], ci, cj)
    return _block_score(level, 1, ci, cj, 0, 0)


@njit(cache=True)
def smooth_score(level, geo, pts, x, y, th):
    """Mean likelihood of points ``pts`` (2, P) at pose (x, y, th), ``level`` (a pyramid's level 0)
    interpolated bilinearly between cell centres: continuous in the pose, for the refinement below."""
    x0, y0, res = geo[0], geo[1], geo[2]
    h, w = level.shape
    c = math.cos(th)
    s = math.sin(th)
    total = 0.0
    for p in range(pts.shape[1]):
        u = (x + c * pts[0, p] - s * pts[1, p] - x0) / res - 0.5
        v = (y + s * pts[0, p] + c * pts[1, p] - y0) / res - 0.5
        j = int(math.floor(u))
        i = int(math.floor(v))
        fu = u - j
        fv = v - i
        for di in range(2):
            for dj in range(2):
                ii = i + di
                jj = j + dj
                if 0 <= ii < h and 0 <= jj < w:
                    total += level[ii, jj] * (fv if di else 1.0 - fv) * (fu if dj else 1.0 - fu)
    return total / (255.0 * max(pts.shape[1], 1))


@njit(cache=True)
def refine_pose(level, geo, pts, pose, steps):
    """Hill climb of :func:`smooth_score` from ``pose``: moves of ``steps`` = (linear, angular, halvings),
    each axis both ways, halving the steps when no move gains. The branch and bound's answer is exact only to
    its cell and angle step; this takes it to a fraction of them."""
    x, y, t = pose[0], pose[1], pose[2]
    best = smooth_score(level, geo, pts, x, y, t)
    ls, az = steps[0], steps[1]
    for _ in range(int(steps[2]) + 1):
        moved = True
        while moved:
            moved = False
            for k in range(6):
                dx = ls if k == 0 else (-ls if k == 1 else 0.0)
                dy = ls if k == 2 else (-ls if k == 3 else 0.0)
                dt = az if k == 4 else (-az if k == 5 else 0.0)
                sc = smooth_score(level, geo, pts, x + dx, y + dy, t + dt)
                if sc > best:
                    best = sc
                    x += dx
                    y += dy
                    t += dt
                    moved = True
        ls *= 0.5
        az *= 0.5
    return x, y, t, best


def match(pyr: Pyramid, pts: np.ndarray, guess, half_xy: float, half_theta: float, min_score: float):
    """(x, y, theta, score) of the best pose of ``pts`` (P, 2) within ``half_xy`` metres and ``half_theta``
    radians of ``guess``; the angle step moves the farthest point by at most one cell, and the coarsest blocks
    are about a quarter of the window. score < 0: none above ``min_score``."""
    p = np.ascontiguousarray(np.asarray(pts, dtype=np.float64).T)
    reach = max(float(np.hypot(p[0], p[1]).max()), pyr.res)
    da = pyr.res / reach
    cells = math.ceil(half_xy / pyr.res)
    top = max(0, min(pyr.levels.shape[0] - 1, int(math.floor(math.log2(max(cells / 2.0, 1.0))))))
    window = np.array([cells, math.ceil(half_theta / da), da, top])
    return branch_and_bound(pyr.levels, geometry(pyr), p, np.asarray(guess, dtype=np.float64), window,
                            float(min_score))


def geometry(pyr: Pyramid) -> np.ndarray:
    return np.array([pyr.x0, pyr.y0, pyr.res])
