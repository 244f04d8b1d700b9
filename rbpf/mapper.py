"""The known-pose mapper: integrates laser scans into occupancy grids (the only module that writes cells).

Inverse sensor model in log-odds (binary Bayes filter, Probabilistic Robotics 4.2 / 9.2; the seeds' formula):
``l_t = clamp(l_{t-1} + inverse_model - l_0, lMin, lMax)``, inverse_model = ``lOcc`` for the end cell of a
hit and ``lFree`` for the cells the ray crossed before it. The counting (reflection) model is kept beside it:
``hits / visits`` per cell, and the mean hit point, which the scan matcher uses.

Per beam, with the laser at its world pose:
- NaN, inf and readings <= 0 are ignored;
- a reading at or above ``maxRange`` is a no-hit: it clears free space up to ``maxUrange``;
- a reading above ``maxUrange`` clears free space up to ``maxUrange`` and marks nothing;
- a no-return ray (a reading at or above ``maxRange``) changes no log-odds from the first cell on that the
  map already holds as occupied (p >= 0.65, the map files' threshold) or that another beam of the same scan
  ended in (``no_hit_stop``, config ``noHitStop``): a laser returns nothing from dark or shiny surfaces now and
  then, and such a ray would otherwise clear the wall it missed and everything behind it. With 1 % of such
  dropouts, the walls of a simulated 4000-beam 360-degree laser were recalled at 0.80 without this rule and at
  0.99 with it (0.99 with no dropouts at all). The counting model (hits, visits: what the scan matcher reads)
  still counts the ray's visits, as GMapping's does, so the rule changes the map, not the trajectory;
- otherwise the cells from the laser's cell up to (not including) the end cell are free, the end cell is hit;
- within one scan, a cell that is the end cell of a hit is not cleared by the scan's other beams (with a
  dense laser, rays grazing a wall pass through the wall cells their neighbours ended in and would wear the
  walls away: recall of the walls of a simulated 4000-beam laser fell to 0.87 without this rule).
Rays are traced exactly cell by cell (:func:`rbpf.raycast.ray_cells`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from rbpf.occupancy import OCCUPIED_THRESH, log_odds
from rbpf.raycast import max_cells, ray_cells
from scanmatch.tiles import HITS, MARK, MX, MY, QSCALE, STATE, VISITS, VISITS_MAX, occupancy_state


# no-return rays stop at cells the map files call occupied
STOP_LO = log_odds(OCCUPIED_THRESH)


class SensorModel(NamedTuple):
    l_occ: float = 0.85       # log-odds of a hit cell (p = 0.70)
    l_free: float = -0.4      # log-odds of a crossed cell (p = 0.40)
    l_0: float = 0.0          # prior log-odds (p = 0.5)
    l_min: float = -2.0       # clamping bounds (p = 0.12 .. 0.97)
    l_max: float = 3.5
    max_range: float = 80.0   # readings at or above: no hit
    max_urange: float = 80.0  # rays are cut here
    no_hit_stop: bool = True  # a no-return ray clears no log-odds past the first occupied cell


@njit(cache=True, inline="always")
def _laser_pose(px, py, pt, mx, my, mt):
    c = math.cos(pt)
    s = math.sin(pt)
    return px + c * mx - s * my, py + s * mx + c * my, pt + mt


@njit(cache=True)
def beam_ends(poses, mount, ranges, angles, max_range, max_urange):
    """Laser origins (N,) and the world end points (N, B) of each beam's ray (NaN where the beam is ignored),
    plus a hit flag per beam (the same for every pose)."""
    n = poses.shape[0]
    nb = ranges.shape[0]
    lx = np.empty(n)
    ly = np.empty(n)
    ex = np.empty((n, nb))
    ey = np.empty((n, nb))
    hit = np.zeros(nb, dtype=np.bool_)
    length = np.empty(nb)
    for b in range(nb):
        r = ranges[b]
        if not (r > 0.0) or math.isinf(r):
            length[b] = math.nan
            continue
        if r >= max_range or r > max_urange:
            length[b] = max_urange
        else:
            length[b] = r
            hit[b] = True
    for k in range(n):
        x, y, t = _laser_pose(poses[k, 0], poses[k, 1], poses[k, 2], mount[0], mount[1], mount[2])
        lx[k] = x
        ly[k] = y
        for b in range(nb):
            L = length[b]
            if L != L:
                ex[k, b] = math.nan
                ey[k, b] = math.nan
            else:
                a = t + angles[b]
                ex[k, b] = x + L * math.cos(a)
                ey[k, b] = y + L * math.sin(a)
    return lx, ly, ex, ey, hit


@njit(cache=True, inline="always")
def _visit(pool, t, a, b):
    """One more visit of cell (a, b) of tile t; at VISITS_MAX visits both counters are halved first, rounded
    alike (their ratio kept to within a count, hits still at most visits), so they stay within a byte."""
    v = pool[t, a, b, VISITS]
    if v >= VISITS_MAX:
        pool[t, a, b, HITS] = (pool[t, a, b, HITS] + 1) >> 1
        v = (v + 1) >> 1
    pool[t, a, b, VISITS] = v + 1


@njit(cache=True, inline="always")
def _observe(pool, lo, t, a, b, dl, l_min, l_max, has_lo):
    """One inverse-sensor-model update of cell (a, b) of tile t: log-odds += dl, clamped (where the map keeps
    log-odds); one more visit."""
    if has_lo:
        lo[t, a, b] = min(max(lo[t, a, b] + dl, l_min), l_max)
    _visit(pool, t, a, b)


@njit(cache=True, inline="always")
def _hit(pool, t, a, b, ox, oy, res):
    """One more hit of cell (a, b) of tile t at offset (ox, oy) metres from its lower-left corner: the running
    mean of the hit offsets (MX, MY, in 1/QSCALE of a cell, rounded) takes it in. The cell was visited first,
    so hits stay at most visits."""
    h = pool[t, a, b, HITS] + 1
    pool[t, a, b, HITS] = h
    qx = min(max(ox / res * QSCALE, 0.0), QSCALE)
    qy = min(max(oy / res * QSCALE, 0.0), QSCALE)
    mx = np.float64(pool[t, a, b, MX])
    my = np.float64(pool[t, a, b, MY])
    pool[t, a, b, MX] = np.uint8(int(math.floor(mx + (qx - mx) / h + 0.5)))
    pool[t, a, b, MY] = np.uint8(int(math.floor(my + (qy - my) / h + 0.5)))


@njit(cache=True, inline="always")
def _mark_end_cells(pool, tables, k, q, ex, ey, hit, inv, shift, tox, toy, on):
    """Mark (``on``) or unmark the end cells of the hits of ray set q in map k: a marked cell's STATE has its
    MARK bit set, so the ray tracing sees the mark in the cell it reads anyway."""
    m = (1 << shift) - 1
    for b in range(hit.shape[0]):
        if hit[b] and ex[q, b] == ex[q, b]:
            i = int(math.floor(ex[q, b] * inv))
            j = int(math.floor(ey[q, b] * inv))
            t = tables[k, (j >> shift) - toy, (i >> shift) - tox]
            v = pool[t, j & m, i & m, STATE]
            if on:
                pool[t, j & m, i & m, STATE] = v | MARK
            else:
                pool[t, j & m, i & m, STATE] = v & (MARK - 1)


@njit(cache=True, parallel=True)
def _integrate(maps, lo, occ_thr, which, rays, hit, noret, update, nbuf):
    """The rays ``rays`` = (sx, sy, ex, ey) (start and end points, a row a map of ``which``) into the maps
    (:data:`scanmatch.tiles.Grid` with the stack of tables) and their log-odds ``lo``; ``update`` = (l_occ,
    l_free, l_0, l_min, l_max, stop_lo), the inverse sensor model; ``nbuf`` room for the longest ray's cells."""
    pool, _, tables, tox, toy, shift, res = maps
    sx, sy, ex, ey = rays
    l_occ, l_free, l_0, l_min, l_max, stop_lo = update
    m = (1 << shift) - 1
    inv = 1.0 / res
    d_occ = l_occ - l_0
    d_free = l_free - l_0
    nb = ex.shape[1]
    has_lo = lo.shape[0] > 0
    for q in prange(which.shape[0]):
        k = which[q]
        bi = np.empty(nbuf, dtype=np.int64)
        bj = np.empty(nbuf, dtype=np.int64)
        # 1. the end cells of this scan's hits are marked (the MARK bit of their state): other beams of the
        # same scan do not clear them (a dense laser's grazing rays would otherwise wear walls away). The tiles
        # are this map's own (made writable along every ray), and the marks are undone in step 3.
        _mark_end_cells(pool, tables, k, q, ex, ey, hit, inv, shift, tox, toy, True)
        # 2. the free cells of every ray (the end cell of a hit excluded)
        for b in range(nb):
            x1 = ex[q, b]
            if x1 != x1:
                continue
            y1 = ey[q, b]
            n = ray_cells(sx[q, b] * inv, sy[q, b] * inv, x1 * inv, y1 * inv, bi, bj)
            last = n - 1 if hit[b] else n
            blocked = False
            ptx = pty = -1   # the tile of the cell before: a ray stays in one tile for many cells
            t = -1
            for c in range(last):
                i = bi[c]
                j = bj[c]
                tx = (i >> shift) - tox
                ty = (j >> shift) - toy
                if tx != ptx or ty != pty:
                    t = tables[k, ty, tx]
                    ptx = tx
                    pty = ty
                if pool[t, j & m, i & m, STATE] & MARK:
                    blocked = blocked or noret[b]
                    continue
                # a no-return ray meeting a cell the map holds as occupied: more likely a return the laser
                # missed (a dark or shiny surface, a dropout) than a way through the wall; from there on it
                # changes no log-odds (the counting model still counts the visit)
                blocked = blocked or (noret[b] and has_lo and lo[t, j & m, i & m] >= stop_lo)
                if blocked:
                    _visit(pool, t, j & m, i & m)
                else:
                    _observe(pool, lo, t, j & m, i & m, d_free, l_min, l_max, has_lo)
                # one more visit only lowers hits / visits, and a cell never hit stays in state 0 (tested on its
                # hits, in the cell just written, so the free cells' state bytes are not read)
                if pool[t, j & m, i & m, HITS] > 0:
                    pool[t, j & m, i & m, STATE] = occupancy_state(np.float64(pool[t, j & m, i & m, HITS]),
                                                             np.float64(pool[t, j & m, i & m, VISITS]), occ_thr)
        # 3. the marks undone, then the hits (the cells of steps 2 and 3 are disjoint, so the order is free)
        _mark_end_cells(pool, tables, k, q, ex, ey, hit, inv, shift, tox, toy, False)
        for b in range(nb):
            x1 = ex[q, b]
            if hit[b] and x1 == x1:
                y1 = ey[q, b]
                i = int(math.floor(x1 * inv))
                j = int(math.floor(y1 * inv))
                t = tables[k, (j >> shift) - toy, (i >> shift) - tox]
                _observe(pool, lo, t, j & m, i & m, d_occ, l_min, l_max, has_lo)
                _hit(pool, t, j & m, i & m, x1 - i * res, y1 - j * res, res)
                pool[t, j & m, i & m, STATE] = occupancy_state(np.float64(pool[t, j & m, i & m, HITS]),
                                                         np.float64(pool[t, j & m, i & m, VISITS]), occ_thr)


def integrate_scan(grids, which, poses, mount, ranges, angles, model: SensorModel,
                   ray_back: float = math.inf) -> None:
    """Integrate one scan into maps ``which`` of ``grids`` (a GridSet), the robot at ``poses[q]`` for map
    ``which[q]``. One call does all maps: copies shared tiles first, then writes in parallel.

    ``ray_back`` finite: only the hits' rays, each traced from ``ray_back`` metres before its end (from the
    laser where it is shorter; 0: the end cell alone, as GMapping's particles have it, their node turning the
    matcher's map generation off). The scan matcher reads cells only around end points, where the hits' last
    few cells hold the counts that matter, for a fraction of the cells of whole rays."""
    which = np.ascontiguousarray(which, dtype=np.int64)
    poses = np.ascontiguousarray(poses, dtype=np.float64).reshape(-1, 3)
    if poses.shape[0] != which.shape[0]:
        raise ValueError(f"{poses.shape[0]} poses for {which.shape[0]} maps")
    ranges = np.ascontiguousarray(ranges, dtype=np.float64)
    angles = np.ascontiguousarray(angles, dtype=np.float64)
    if ranges.shape != angles.shape:
        raise ValueError(f"{ranges.shape[0]} ranges but {angles.shape[0]} beam angles")
    mount = np.ascontiguousarray(mount, dtype=np.float64)
    lx, ly, ex, ey, hit = beam_ends(poses, mount, ranges, angles, float(model.max_range), float(model.max_urange))
    with np.errstate(invalid="ignore"):
        fx = ex[np.isfinite(ex)]
        fy = ey[np.isfinite(ey)]
    xs = np.concatenate([lx, fx])
    ys = np.concatenate([ly, fy])
    grids.ensure_bounds(xs.min(), ys.min(), xs.max(), ys.max())
    nb = ex.shape[1]
    if math.isinf(ray_back):
        sx = np.repeat(lx[:, None], nb, axis=1)
        sy = np.repeat(ly[:, None], nb, axis=1)
    else:
        ex[:, ~hit] = np.nan
        ey[:, ~hit] = np.nan
        dx = ex - lx[:, None]
        dy = ey - ly[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            f = np.maximum(0.0, 1.0 - float(ray_back) / np.hypot(dx, dy))
        sx = lx[:, None] + f * dx
        sy = ly[:, None] + f * dy
    grids.make_writable(which, sx, sy, ex, ey)
    nbuf = max_cells(model.max_urange / grids.resolution + 2)
    # the no-return rays the rule stops (none with no_hit_stop off); not a real return beyond maxUrange
    noret = np.isfinite(ranges) & (ranges >= model.max_range) & bool(model.no_hit_stop)
    update = (float(model.l_occ), float(model.l_free), float(model.l_0), float(model.l_min), float(model.l_max),
              float(STOP_LO))
    _integrate(grids.view(), grids.lo, grids.occ_thr, which, (sx, sy, ex, ey), hit, noret, update, nbuf)


