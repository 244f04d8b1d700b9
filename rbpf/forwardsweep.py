"""The coordinate ascent of the MAP map (``rbpf.forward``): a cell's change of the objective when it flips,
evaluated beam by beam from each beam's first occupied cells, and the sweeps over the candidate cells."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rbpf.forwardmodel import CNT, DEPTH, LL, NORET, TOL, Z, _loglik_at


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
