"""The MAP occupancy grid of a forward (beam) sensor model (``mapModel = "forward"``; Probabilistic Robotics
9.4, Table 9.3; Thrun 2003, *Learning occupancy grid maps with forward sensor models*).

The inverse model updates every cell on its own, so it cannot explain data that contradict each other: a
wall seen from both sides comes out thick, a ray that grazes a wall erodes it. Here the map is one binary
hypothesis m, and the map kept is the one that maximises

    sum over beams of log p(z | x, m)  +  l0 * (number of occupied cells)

where ``p(z | x, m)`` depends on the occupied cells along the beam (Probabilistic Robotics 6.3): each returns
the beam with probability ``p_ret`` (a cell is larger than the surface in it; the rest pass on to the next),
a return is a Gaussian round the cell's distance along the beam; besides, unexpected short readings
(exponential, before the first occupied cell), random readings, and no-returns: a dropout, or a beam that
passed every occupied cell. A beam counts its first ``DEPTH`` occupied cells (past them it is absorbed).

Optimisation is the seeds' coordinate ascent: each cell in turn takes the value (free or occupied) with the
higher objective, sweeps repeat until no cell changes. The objective never decreases. The cells optimised
are those within ``BAND`` cells of some hit's end cell (a cell farther from every end point only moves its
beams' returns away from their readings) and those the inverse map holds as occupied; every other cell is
free. ``BAND`` is 0: a wall is claimed only where a reading ends, as map_server's picture of the map implies
(a cell beside an end point can still gain a little through the hit Gaussian's tail, a one-cell shift of the
wall the evidence does not tell apart). Each beam keeps its candidate cells in order
and its first occupied ones, so a flip costs the beams through that cell whose first occupied cells it
changes. A free cell's beams that pass it can each raise its change by at most a bound, so a sweep stops
reading them once the cell cannot flip; and it evaluates a chunk of cells on all threads at once, then visits
them in order, evaluating again only those that a flip in the chunk touched: the result is that of the
sweep cell by cell.

The map starts from the inverse-model map (its occupied cells). The mixture (weights, the hit Gaussian's
standard deviation, the short readings' rate, ``p_ret``) is fitted to the log by expectation maximisation
(Probabilistic Robotics Table 6.2, the returning cell one more hidden cause) against that map, then again
against the map optimised with it; the prior ``l0`` is the log-odds of the inverse map's share of occupied
cells among its observed ones.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numba
from numba import njit, prange

from rbpf.forwardfit import fit_model
from rbpf.forwardmodel import CNT, D0, DEPTH, LL, NORET, ROW, Z, BeamModel, _loglik_at
from rbpf.forwardsweep import _sweep


BAND = 0                # cells round each hit's end cell whose occupancy is optimised (0: that cell)
MAX_SWEEPS = 50
CHUNK = 512             # cells a sweep evaluates at once on all threads before it visits them in order
SPLIT = 7.0             # a cell more than this many hit sigmas before a beam's reading is one the beam passes


class Rays(NamedTuple):
    """The beams of a set of scans: origin (world, m), unit direction, measured range (m; maxUrange for a
    no-return), no-return flag, and the scan each belongs to."""
    ox: np.ndarray
    oy: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    z: np.ndarray
    noret: np.ndarray
    scan: np.ndarray


def collect_rays(scans, poses, max_range, max_urange) -> Rays:
    """The beams of ``scans[k]`` (ranges, angles, laser_pose) taken at robot pose ``poses[k]``, as the mapper
    reads them: NaN, inf and non-positive readings left out; a reading at or beyond ``max_range`` or beyond
    ``max_urange`` a no-return, its ray cut at ``max_urange``."""
    parts = []
    for k, s in enumerate(scans):
        if k >= len(poses):
            break
        r = np.asarray(s.ranges, dtype=np.float64)
        a = np.asarray(s.angles, dtype=np.float64)
        mount = np.asarray(s.laser_pose, dtype=np.float64)
        px, py, pt = poses[k]
        c, sn = math.cos(pt), math.sin(pt)
        lx, ly, lt = px + c * mount[0] - sn * mount[1], py + sn * mount[0] + c * mount[1], pt + mount[2]
        ok = np.isfinite(r) & (r > 0.0)
        r, a = r[ok], a[ok]
        nr = (r >= max_range) | (r > max_urange)
        z = np.where(nr, max_urange, r)
        n = r.shape[0]
        parts.append((np.full(n, lx), np.full(n, ly), np.cos(lt + a), np.sin(lt + a), z, nr, np.full(n, k)))
    if not parts:
        e = np.zeros(0)
        return Rays(e, e, e, e, e, np.zeros(0, dtype=np.bool_), np.zeros(0, dtype=np.int64))
    cols = list(zip(*parts))
    return Rays(*(np.concatenate(c).astype(t) for c, t in
                  zip(cols, (np.float64, np.float64, np.float64, np.float64, np.float64, np.bool_, np.int64))))


# ---- the beams' candidate cells ----------------------------------------------------------------------
@njit(cache=True, parallel=True)
def _trace(rays, cand, geo, off, inc_cand, inc_d, fill):
    """Walk every beam's ray cell by cell (Amanatides & Woo) from its origin to its length (its reading plus
    ``reach`` m for a hit, maxUrange for a no-return) and count (``fill`` False) or write its candidate cells
    in order: their index in ``inc_cand`` and the distance to the middle of the ray's chord through them."""
    ox, oy, dx, dy, z, noret = rays
    i0, j0, res, reach = geo
    h, w = cand.shape
    n = ox.shape[0]
    for b in prange(n):
        length = z[b] if noret[b] else z[b] + reach
        u0 = ox[b] / res - i0
        v0 = oy[b] / res - j0
        i = int(math.floor(u0))
        j = int(math.floor(v0))
        ddx, ddy = dx[b], dy[b]
        si = 1 if ddx > 0 else -1
        sj = 1 if ddy > 0 else -1
        tdx = res / abs(ddx) if ddx != 0.0 else math.inf
        tdy = res / abs(ddy) if ddy != 0.0 else math.inf
        tmx = ((i + 1 - u0) if ddx > 0 else (u0 - i)) * tdx if ddx != 0.0 else math.inf
        tmy = ((j + 1 - v0) if ddy > 0 else (v0 - j)) * tdy if ddy != 0.0 else math.inf
        t_in = 0.0
        k = 0
        while True:
            t_out = min(tmx, tmy, length)
            if 0 <= i < w and 0 <= j < h:
                c = cand[j, i]
                if c >= 0:
                    if fill:
                        inc_cand[off[b] + k] = c
                        inc_d[off[b] + k] = 0.5 * (t_in + t_out)
                    k += 1
            if t_out >= length:
                break
            if tmx < tmy:
                i += si
                t_in = tmx
                tmx += tdx
            else:
                j += sj
                t_in = tmy
                tmy += tdy
        if not fill:
            off[b + 1] = k


@njit(cache=True, inline="always")
def _ends_near(inc_d, z, noret, b, k, split):
    """Whether beam b's reading lies within ``split`` m past its k-th candidate cell (else the beam passes it)."""
    return not noret[b] and inc_d[k] >= z[b] - split


@njit(cache=True)
def _invert(off, inc_cand, inc_d, n_cand, z, noret, split):
    """The incidences by candidate cell: cand_off (n_cand + 1), and for each the beam and the cell's distance
    along it (read in order by the sweeps). A cell's beams that end near it come first, then those that pass
    it (the cell lies more than ``split`` m before their reading, or the beam is a no-return): cand_pass[c] is
    where the passing ones start."""
    cnt = np.zeros(n_cand + 1, dtype=np.int64)
    ends = np.zeros(n_cand, dtype=np.int64)
    for b in range(off.shape[0] - 1):
        for k in range(off[b], off[b + 1]):
            c = inc_cand[k]
            cnt[c + 1] += 1
            if _ends_near(inc_d, z, noret, b, k, split):
                ends[c] += 1
    cand_off = np.cumsum(cnt)
    cand_pass = cand_off[:-1] + ends
    at_end = cand_off[:-1].copy()
    at_pass = cand_pass.copy()
    cand_beam = np.empty(inc_cand.shape[0], dtype=np.int32)
    cand_d = np.empty(inc_cand.shape[0], dtype=np.float32)
    for b in range(off.shape[0] - 1):
        for k in range(off[b], off[b + 1]):
            c = inc_cand[k]
            if _ends_near(inc_d, z, noret, b, k, split):
                q = at_end[c]
                at_end[c] += 1
            else:
                q = at_pass[c]
                at_pass[c] += 1
            cand_beam[q] = b
            cand_d[q] = inc_d[k]
    return cand_off, cand_pass, cand_beam, cand_d


@njit(cache=True, parallel=True)
def _along(off, inc_cand, inc_d, occ, rows, model):
    """Every beam's first DEPTH occupied cells (their distances), their count and its log-likelihood."""
    for b in prange(off.shape[0] - 1):
        n = 0
        for k in range(off[b], off[b + 1]):
            if occ[inc_cand[k]]:
                rows[b, n] = inc_d[k]
                n += 1
                if n == DEPTH:
                    break
        rows[b, CNT] = n
        rows[b, LL] = _loglik_at(rows[b], n, rows[b, Z], rows[b, NORET] > 0.5, model)


@njit(cache=True)
def _band(ex, ey, i0, j0, res, h, w, band, out):
    """Mark the cells within ``band`` cells (a square) of each end point (ex, ey)."""
    for b in range(ex.shape[0]):
        i = int(math.floor(ex[b] / res)) - i0
        j = int(math.floor(ey[b] / res)) - j0
        for jj in range(max(j - band, 0), min(j + band + 1, h)):
            for ii in range(max(i - band, 0), min(i + band + 1, w)):
                out[jj, ii] = True


# ---- the map -----------------------------------------------------------------------------------------
class ForwardMap(NamedTuple):
    occ: np.ndarray            # (H, W) bool: the MAP map's occupied cells
    model: BeamModel
    l0: float
    objective: list            # the objective after the start and after each sweep
    flips: list                # cells changed by each sweep
    loglik: np.ndarray         # per beam, under the final map
    loglik_start: np.ndarray   # per beam, under the inverse map's occupied cells
    zstar: np.ndarray          # per beam, under the final map (inf: none along the ray)
    candidates: int
    incidences: int


def _candidates(start, origin, res, rays: Rays):
    """The candidate cells (within BAND cells of a hit's end cell, or occupied in ``start``) in row order, as
    rows and columns, and every beam's candidate cells in order along it: (cj, ci, off, inc_cand, inc_d)."""
    h, w = start.shape
    i0 = int(round(origin[0] / res))
    j0 = int(round(origin[1] / res))
    hit = ~rays.noret
    ex = rays.ox[hit] + rays.z[hit] * rays.dx[hit]
    ey = rays.oy[hit] + rays.z[hit] * rays.dy[hit]
    band = np.zeros((h, w), dtype=np.bool_)
    _band(ex, ey, i0, j0, float(res), h, w, BAND, band)
    band |= start
    cand = np.full((h, w), -1, dtype=np.int32)
    cj, ci = np.nonzero(band)
    cand[cj, ci] = np.arange(cj.size, dtype=np.int32)
    geo = (float(i0), float(j0), float(res), float((BAND + 1) * res))
    arrays = (rays.ox, rays.oy, rays.dx, rays.dy, rays.z, rays.noret)
    off = np.zeros(rays.ox.shape[0] + 1, dtype=np.int64)
    _trace(arrays, cand, geo, off, np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.float32), False)
    off = np.cumsum(off)
    if off[-1] >= 2**31:
        raise ValueError(f"{off[-1]} beam-cell pairs: more than the forward map's index holds")
    inc_cand = np.empty(off[-1], dtype=np.int32)
    inc_d = np.empty(off[-1], dtype=np.float32)
    _trace(arrays, cand, geo, off, inc_cand, inc_d, True)
    return cj, ci, off, inc_cand, inc_d


def forward_map(prob, origin, res, rays: Rays, max_urange, occupied=0.65, model=None, l0=None,
                max_sweeps=MAX_SWEEPS) -> ForwardMap:
    """The MAP map over the cells of ``prob`` (the inverse map: probabilities, NaN unobserved, row 0 = lowest
    y, cell (0, 0) at ``origin``), started from its cells above ``occupied``. Where ``model`` is not given it is
    fitted to the start, the map optimised, the model fitted again to that map and the map optimised once more
    (the start's thick walls would otherwise set the return probability); ``l0`` from the start's share of
    occupied cells where not given."""
    with np.errstate(invalid="ignore"):
        start = prob > occupied                # NaN (unobserved) compares False
    return forward_map_from(start, np.count_nonzero(np.isfinite(prob)), origin, res, rays, max_urange, model, l0,
                            max_sweeps)


def forward_map_from(start, observed: int, origin, res, rays: Rays, max_urange, model=None, l0=None,
                     max_sweeps=MAX_SWEEPS) -> ForwardMap:
    """:func:`forward_map` from its start alone: ``start`` (H, W) bool, the inverse map's occupied cells (not
    changed), and ``observed``, the number of its observed cells; the caller need not hold the map of floats."""
    h, w = start.shape
    cj, ci, off, inc_cand, inc_d = _candidates(start, origin, res, rays)
    occ = start[cj, ci].astype(np.uint8)
    nb = rays.ox.shape[0]
    if l0 is None:
        share = min(max(start.sum() / max(observed, 1), 1e-3), 0.5)
        l0 = math.log(share / (1.0 - share))
    rows = np.zeros((nb, ROW))
    rows[:, Z] = rays.z
    rows[:, NORET] = rays.noret

    def fit(occ):
        _along(off, inc_cand, inc_d, occ, rows, BeamModel(z_max=max_urange).as_tuple())
        cnt = rows[:, CNT].astype(np.int64)
        dist = np.where(np.arange(DEPTH)[None, :] < cnt[:, None], rows[:, D0:D0 + DEPTH], np.inf)
        return fit_model(rays.z, rays.noret, dist, cnt, max_urange, res, start=BeamModel(z_max=max_urange))

    fitted = model is None
    if fitted:
        model = fit(occ)
    # a cell farther than this before a beam's reading adds a return at most exp(-SPLIT^2 / 2) of the hit
    # Gaussian's peak: the sweeps' bound (it holds whatever sigma the refit finds, only its tightness changes)
    split = float(max(SPLIT * model.sigma, res))
    cand_off, cand_pass, cand_beam, cand_d = _invert(off, inc_cand, inc_d, cj.size, rays.z, rays.noret, split)
    index = (off, inc_cand, inc_d, cand_off, cand_pass, cand_beam, cand_d)
    most = max(int(np.diff(cand_off).max()) if cj.size else 0, 1)
    threads = numba.get_num_threads()
    bufs = (np.empty((threads, most, DEPTH)), np.empty((threads, most)), np.empty((threads, most), dtype=np.int64))

    def ascend(occ, mt):
        _along(off, inc_cand, inc_d, occ, rows, mt)
        objective, flips = [float(rows[:, LL].sum() + l0 * occ.sum())], []
        dirty = np.ones(occ.shape[0], dtype=np.bool_)
        touched = np.zeros(occ.shape[0], dtype=np.bool_)
        for _ in range(max_sweeps):
            n, g = _sweep(index, (occ, rows, dirty, touched), float(l0), mt, bufs, split, CHUNK)
            flips.append(int(n))
            objective.append(objective[-1] + float(g))
            if n == 0:
                break
        return objective, flips

    if fitted:
        ascend(occ, model.as_tuple())
        model = fit(occ)
    mt = model.as_tuple()
    _along(off, inc_cand, inc_d, start[cj, ci].astype(np.uint8), rows, mt)
    ll_start = rows[:, LL].copy()
    objective, flips = ascend(occ, mt)
    ll = rows[:, LL].copy()
    first = np.where(rows[:, CNT] > 0, rows[:, D0], np.inf)
    out = np.zeros((h, w), dtype=np.bool_)
    out[cj, ci] = occ.astype(np.bool_)
    return ForwardMap(out, model, float(l0), objective, flips, ll, ll_start, first, int(cj.size),
                      int(off[-1]))


def objective_of(occ_cells, prob, origin, res, rays: Rays, max_urange, model: BeamModel, l0: float):
    """The objective (and per-beam log-likelihoods) of a given binary map over the candidate cells of
    ``forward_map`` with the same inputs: for comparing maps under one model."""
    fm = forward_map(np.where(occ_cells, 1.0, np.where(np.isfinite(prob), 0.0, np.nan)), origin, res, rays,
                     max_urange, occupied=0.5, model=model, l0=l0, max_sweeps=0)
    return fm.objective[0], fm.loglik_start
