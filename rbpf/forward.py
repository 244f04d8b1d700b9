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
higher objective, sweeps repeat until no cell changes. The objective never decreases. Only cells within
``BAND`` cells of some hit's end cell can raise it by being occupied (a cell farther from every end point
only moves its beams' returns away from their readings), so those cells and the cells the inverse map holds
as occupied are the ones optimised; every other cell is free. Each beam keeps its candidate cells in order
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


BAND = 2                # cells round each hit's end cell whose occupancy is optimised
SIGMA_FLOOR = 0.5       # the hit Gaussian's standard deviation at least this many cells (the cell's own size)
MAX_SWEEPS = 50
EM_PASSES = 10
DEPTH = 3              # occupied cells a beam reaches: past the third it counts as absorbed
TOL = 1e-9              # a flip must raise the objective by more than this
CHUNK = 512             # cells a sweep evaluates at once on all threads before it visits them in order
SPLIT = 7.0             # a cell more than this many hit sigmas before a beam's reading is one the beam passes


class BeamModel(NamedTuple):
    """The beam model's mixture (Probabilistic Robotics 6.3): weights of hit, short, no-return (max) and
    random readings; the hit Gaussian's standard deviation (m); the short readings' rate (1/m); the range of
    the random readings (m); the chance that an occupied cell the beam crosses returns it (the rest pass on
    to the next occupied cell: a cell is a 5 cm square, the surface in it may cover a part of the chord)."""
    w_hit: float = 0.7
    w_short: float = 0.1
    w_max: float = 0.05
    w_rand: float = 0.15
    sigma: float = 0.05
    lam: float = 0.5
    z_max: float = 30.0
    p_ret: float = 0.9

    def as_tuple(self):
        return (float(self.w_hit), float(self.w_short), float(self.w_max), float(self.w_rand), float(self.sigma),
                float(self.lam), float(self.z_max), float(self.p_ret))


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


# ---- the beam model ------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def beam_loglik(z, noret, first, hits, through, model):
    """log p(z | m) of one beam from what the map puts along it: ``first`` the distance to the first occupied
    cell (inf: none), ``hits`` = sum over its occupied cells k (in order) of p_ret (1 - p_ret)^(k-1)
    N(z; d_k, sigma) (the reading returned by cell k), ``through`` = (1 - p_ret)^(occupied cells)."""
    w_hit, w_short, w_max, w_rand, sigma, lam, z_max, p_ret = model
    if noret:
        return math.log(w_max + w_hit * through)
    p = w_rand / z_max + w_hit * hits
    if z < first:
        norm = 1.0 if math.isinf(first) else 1.0 - math.exp(-lam * first)
        p += w_short * lam * math.exp(-lam * z) / norm
    return math.log(p)


# a beam's state in one row of 8 float64 (one cache line: a sweep reads it once for every cell it visits): the
# distances of its first DEPTH occupied cells, how many there are, its log-likelihood, its reading, no-return
D0, CNT, LL, Z, NORET = 0, 3, 4, 5, 6
ROW = 8


@njit(cache=True, inline="always")
def _loglik_at(d, cnt, z, noret, model):
    """log-likelihood of a beam whose first ``cnt`` (at most DEPTH) occupied cells lie at distances ``d[:cnt]``."""
    sigma, p_ret = model[4], model[7]
    first = d[0] if cnt > 0 else math.inf
    hits = 0.0
    through = 1.0
    for q in range(cnt):
        if not noret:
            e = (z - d[q]) / sigma
            hits += through * p_ret * math.exp(-0.5 * e * e) / (sigma * 2.5066282746310002)
        through *= 1.0 - p_ret
    return beam_loglik(z, noret, first, hits, through, model)


@njit(cache=True, inline="always")
def _flipped(off, inc_cand, inc_d, occ, b, dc, new, row, out):
    """The distances of beam b's first occupied cells (``row[:CNT]``) after its cell at distance ``dc`` turns
    ``new``, written into ``out``; returns their count, or -1 where the flip changes none of them."""
    cnt = int(row[CNT])
    if new:
        if cnt == DEPTH and dc > row[DEPTH - 1]:
            return -1
        n = 0
        placed = False
        for q in range(cnt):
            if not placed and dc < row[q]:
                out[n] = dc
                n += 1
                placed = True
            if n < DEPTH:
                out[n] = row[q]
                n += 1
        if not placed and n < DEPTH:
            out[n] = dc
            n += 1
        return n
    n = 0
    found = False
    for q in range(cnt):
        if row[q] == dc:
            found = True
        else:
            out[n] = row[q]
            n += 1
    if not found:
        return -1
    if cnt == DEPTH:                 # the next occupied cell along the beam moves up
        last = row[DEPTH - 1]
        for k in range(off[b], off[b + 1]):
            if inc_d[k] > last and occ[inc_cand[k]]:
                out[n] = inc_d[k]
                n += 1
                break
    return n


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
            if not noret[b] and inc_d[k] >= z[b] - split:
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
            if not noret[b] and inc_d[k] >= z[b] - split:
                q = at_end[c]
                at_end[c] += 1
            else:
                q = at_pass[c]
                at_pass[c] += 1
            cand_beam[q] = b
            cand_d[q] = inc_d[k]
    return cand_off, cand_pass, cand_beam, cand_d


@njit(cache=True, inline="always")
def _pass_bound(model, split):
    """The most a beam's log-likelihood can rise when a cell more than ``split`` m before its reading turns
    occupied: the cell adds a return at least ``split`` from the reading, every other term stays or falls (the
    cells behind it return less, a short reading can no longer be one), and the beam's probability is at least
    the random readings' density."""
    w_hit, w_rand, sigma, z_max, p_ret = model[0], model[3], model[4], model[6], model[7]
    e = split / sigma
    g = math.exp(-0.5 * e * e) / (sigma * 2.5066282746310002)
    return math.log1p(w_hit * p_ret * g / (w_rand / z_max)) + 1e-12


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


@njit(cache=True, inline="always")
def _try(index, occ, rows, model, buf, c, p, new):
    """Beam ``cand_beam[p]`` with candidate cell c turned ``new``: its new first cells and log-likelihood into
    ``buf`` at c's slot; returns the change of its log-likelihood (0 where the flip changes none of them)."""
    off, inc_cand, inc_d, cand_off, cand_pass, cand_beam, cand_d = index
    bd, bll, bcnt = buf
    b = cand_beam[p]
    q = p - cand_off[c]
    row = rows[b]
    n = _flipped(off, inc_cand, inc_d, occ, b, np.float64(cand_d[p]), new, row, bd[q])
    bcnt[q] = n
    if n < 0:
        return 0.0
    bll[q] = _loglik_at(bd[q], n, row[Z], row[NORET] > 0.5, model)
    return bll[q] - row[LL]


@njit(cache=True)
def _evaluate(index, occ, rows, model, buf, c, l0, eps):
    """The objective's change if cell c flips, its beams' new states in ``buf``; -inf where the bound shows
    it cannot exceed TOL (a free cell's beams that end near it are read first, then those that pass it, each
    of which can add at most ``eps``: as soon as the rest cannot lift the change above TOL it stops)."""
    off, inc_cand, inc_d, cand_off, cand_pass, cand_beam, cand_d = index
    new = 1 - occ[c]
    delta = l0 if new else -l0
    first_pass, end = cand_pass[c], cand_off[c + 1]
    for p in range(cand_off[c], end):
        if new and p >= first_pass and delta + (end - p) * eps <= TOL:
            return -math.inf
        delta += _try(index, occ, rows, model, buf, c, p, new)
    if new and delta <= TOL:
        return -math.inf
    return delta


@njit(cache=True, parallel=True)
def _speculate(index, occ, rows, model, bufs, cells, n, l0, eps, out):
    """``_evaluate`` of ``cells[:n]`` against the present state, split between the threads (each its own
    buffers), nothing written but ``out``."""
    threads = bufs[2].shape[0]
    per = (n + threads - 1) // threads
    for t in prange(threads):
        buf = (bufs[0][t], bufs[1][t], bufs[2][t])
        for k in range(t * per, min(n, (t + 1) * per)):
            out[k] = _evaluate(index, occ, rows, model, buf, cells[k], l0, eps)


@njit(cache=True)
def _sweep(index, state, l0, model, bufs, split, chunk):
    """One coordinate-ascent sweep over the candidate cells in order: each takes the value with the higher
    objective, the beams through it evaluated with the cell flipped. ``index`` = (off, inc_cand, inc_d,
    cand_off, cand_pass, cand_beam, cand_d), ``state`` = (occ, rows, dirty, touched), ``bufs`` = per thread
    (distances, log-likelihoods, counts) with room for the most beams through a cell. Only the cells marked
    ``dirty`` are evaluated: a cell none of whose beams changed since it was last evaluated would not flip now
    either. A flip marks every candidate cell on the beams it changed.
    The cells are taken ``chunk`` at a time: their changes are evaluated on all threads against the state at
    the chunk's start, then visited in order; a cell that no flip in the chunk has marked before its visit has
    the same change now, so it stays where that is at most TOL; any other is evaluated again (and flips where
    that change exceeds TOL). Returns (flips, gain)."""
    off, inc_cand, inc_d, cand_off, cand_pass, cand_beam, cand_d = index
    occ, rows, dirty, touched = state
    buf = (bufs[0][0], bufs[1][0], bufs[2][0])
    bd, bll, bcnt = buf
    eps = _pass_bound(model, split)
    flips = 0
    gain = 0.0
    n_cells = occ.shape[0]
    cells = np.empty(chunk, dtype=np.int64)
    spec = np.empty(chunk)
    for a in range(0, n_cells, chunk):
        b_end = min(a + chunk, n_cells)
        n = 0
        for c in range(a, b_end):
            if dirty[c]:
                cells[n] = c
                n += 1
        if n == 0:
            continue
        _speculate(index, occ, rows, model, bufs, cells, n, l0, eps, spec)
        touched[a:b_end] = False
        k = 0
        for c in range(a, b_end):
            if not dirty[c]:
                continue
            dirty[c] = False
            guessed = k < n and cells[k] == c
            if guessed:
                k += 1
                if not touched[c] and spec[k - 1] <= TOL:
                    continue
            delta = _evaluate(index, occ, rows, model, buf, c, l0, eps)
            if delta <= TOL:
                continue
            occ[c] = 1 - occ[c]
            flips += 1
            gain += delta
            for p in range(cand_off[c], cand_off[c + 1]):
                q = p - cand_off[c]
                if bcnt[q] >= 0:
                    b = cand_beam[p]
                    # the cells whose flip this beam's change can alter: up to its last counted occupied cell,
                    # before or after (past a third occupied cell a flip changes nothing)
                    reach = math.inf
                    if rows[b, CNT] == DEPTH and bcnt[q] == DEPTH:
                        reach = max(rows[b, DEPTH - 1], bd[q, DEPTH - 1])
                    for r in range(bcnt[q]):
                        rows[b, r] = bd[q, r]
                    rows[b, CNT] = bcnt[q]
                    rows[b, LL] = bll[q]
                    for kk in range(off[b], off[b + 1]):
                        if inc_d[kk] > reach:
                            break
                        dirty[inc_cand[kk]] = True
                        touched[inc_cand[kk]] = True
                elif rows[cand_beam[p], CNT] == DEPTH:
                    # c lies past the beam's third occupied cell: freeing one of those three now finds
                    # another next occupied cell (an exact evaluation of them differs from the guess)
                    b = cand_beam[p]
                    for kk in range(off[b], off[b + 1]):
                        if inc_d[kk] > rows[b, DEPTH - 1]:
                            break
                        if occ[inc_cand[kk]]:
                            touched[inc_cand[kk]] = True
            dirty[c] = False
    return flips, gain


@njit(cache=True)
def _band(ex, ey, i0, j0, res, h, w, band, out):
    """Mark the cells within ``band`` cells (a square) of each end point (ex, ey)."""
    for b in range(ex.shape[0]):
        i = int(math.floor(ex[b] / res)) - i0
        j = int(math.floor(ey[b] / res)) - j0
        for jj in range(max(j - band, 0), min(j + band + 1, h)):
            for ii in range(max(i - band, 0), min(i + band + 1, w)):
                out[jj, ii] = True


# ---- the model's parameters -------------------------------------------------------------------------
@njit(cache=True)
def _em_step(z, noret, dist, count, model):
    """One expectation step of ``fit_model``: the sums of the causes' responsibilities over the beams and the
    weighted sums the maximisation needs, in one pass (numbered as the returned array)."""
    w_hit, w_short, w_max, w_rand, sigma, lam, z_max, p_ret = model
    out = np.zeros(8)      # hit, pass, short, max, rand, hit * (z - d)^2, short * z, return trials
    norm_hit = 1.0 / (sigma * 2.5066282746310002)
    depth = dist.shape[1]
    ph = np.empty(depth)
    for b in range(z.shape[0]):
        zb = z[b]
        p_short = p_rand = p_max = p_pass = 0.0
        tot = 0.0
        ret = p_ret
        for k in range(depth):
            ph[k] = 0.0
            if not noret[b] and math.isfinite(dist[b, k]):
                e = (zb - dist[b, k]) / sigma
                ph[k] = w_hit * ret * math.exp(-0.5 * e * e) * norm_hit
            tot += ph[k]
            ret *= 1.0 - p_ret
        first = dist[b, 0]
        if noret[b]:
            p_max = w_max
            p_pass = w_hit * (1.0 - p_ret) ** count[b]
        else:
            p_rand = w_rand / z_max
            if zb < first:
                norm = 1.0 - math.exp(-lam * first) if math.isfinite(first) else 1.0
                p_short = w_short * lam * math.exp(-lam * zb) / max(norm, 1e-12)
        tot = max(tot + p_short + p_rand + p_max + p_pass, 1e-300)
        for k in range(depth):
            r = ph[k] / tot
            out[0] += r
            if r > 0.0:
                out[5] += r * (zb - dist[b, k]) ** 2
            out[7] += r * (k + 1)
        out[1] += p_pass / tot
        out[2] += p_short / tot
        out[3] += p_max / tot
        out[4] += p_rand / tot
        out[6] += p_short / tot * zb
        out[7] += p_pass / tot * count[b]
    return out


def fit_model(z, noret, dist, count, z_max, res, passes=EM_PASSES, start=BeamModel()) -> BeamModel:
    """The mixture fitted by expectation maximisation (Probabilistic Robotics Table 6.2) to the readings ``z``
    given the distances ``dist`` (B, K) of the first K occupied cells along each beam (inf beyond) and the
    number ``count`` of occupied cells it crosses. The causes: the return of the k-th occupied cell, a short
    reading, a random one, a no-return from a dropout or from a beam that passed every occupied cell. The hit
    Gaussian's sigma at least SIGMA_FLOOR cells, the return probability within [0.5, 0.999]."""
    m = start._replace(z_max=float(z_max))
    z = np.ascontiguousarray(z, dtype=np.float64)
    noret = np.ascontiguousarray(noret, dtype=np.bool_)
    dist = np.ascontiguousarray(dist, dtype=np.float64)
    count = np.ascontiguousarray(count, dtype=np.int64)
    n = float(z.shape[0])
    for _ in range(passes):
        s_hit, s_pass, s_short, s_max, s_rand, s_sq, s_z, trials = _em_step(z, noret, dist, count, m.as_tuple())
        w = np.array([s_hit + s_pass, s_short, s_max, s_rand]) / n
        w = np.maximum(w, 1e-4)
        w /= w.sum()
        sigma = math.sqrt(s_sq / s_hit) if s_hit > 0 else m.sigma
        sigma = max(sigma, SIGMA_FLOOR * res)
        lam = s_short / max(s_z, 1e-9) if s_short > 0 else m.lam
        p_ret = min(max(s_hit / trials, 0.5), 0.999) if trials > 0 else m.p_ret
        m = BeamModel(float(w[0]), float(w[1]), float(w[2]), float(w[3]), float(sigma), float(lam), float(z_max),
                      float(p_ret))
    return m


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


def forward_map(prob, origin, res, rays: Rays, max_urange, occupied=0.65, model=None, l0=None,
                max_sweeps=MAX_SWEEPS) -> ForwardMap:
    """The MAP map over the cells of ``prob`` (the inverse map: probabilities, NaN unobserved, row 0 = lowest
    y, cell (0, 0) at ``origin``), started from its cells above ``occupied``. Where ``model`` is not given it is
    fitted to the start, the map optimised, the model fitted again to that map and the map optimised once more
    (the start's thick walls would otherwise set the return probability); ``l0`` from the start's share of
    occupied cells where not given."""
    h, w = prob.shape
    i0 = int(round(origin[0] / res))
    j0 = int(round(origin[1] / res))
    observed = np.isfinite(prob)
    start = observed & (np.nan_to_num(prob, nan=0.0) > occupied)
    hit = ~rays.noret
    ex = rays.ox[hit] + rays.z[hit] * rays.dx[hit]
    ey = rays.oy[hit] + rays.z[hit] * rays.dy[hit]
    band = np.zeros((h, w), dtype=np.bool_)
    _band(ex, ey, i0, j0, float(res), h, w, BAND, band)
    band |= start
    cand = np.full((h, w), -1, dtype=np.int32)
    cj, ci = np.nonzero(band)
    cand[cj, ci] = np.arange(cj.size, dtype=np.int32)
    occ = start[cj, ci].astype(np.uint8)
    geo = (float(i0), float(j0), float(res), float((BAND + 1) * res))
    arrays = (rays.ox, rays.oy, rays.dx, rays.dy, rays.z, rays.noret)
    nb = rays.ox.shape[0]
    off = np.zeros(nb + 1, dtype=np.int64)
    _trace(arrays, cand, geo, off, np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.float32), False)
    off = np.cumsum(off)
    inc_cand = np.empty(off[-1], dtype=np.int32)
    inc_d = np.empty(off[-1], dtype=np.float32)
    _trace(arrays, cand, geo, off, inc_cand, inc_d, True)
    if off[-1] >= 2**31:
        raise ValueError(f"{off[-1]} beam-cell pairs: more than the forward map's index holds")
    if l0 is None:
        share = min(max(start.sum() / max(observed.sum(), 1), 1e-3), 0.5)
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
