"""Dense map export from a GridSet (probabilities for the outputs) and map-quality figures."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rbpf.grid import LO, GridSet
from rbpf.occupancy import FREE_THRESH, OCCUPIED_THRESH, probability
from scanmatch.tiles import HITS, VISITS, tile_of


def dense_map(grids: GridSet, k: int = 0, model: str = "logodds", bounds=None):
    """(prob, origin_xy) of map k over its observed tiles (or ``bounds`` = (i0, j0, i1, j1) cells), by the
    counting model where the maps keep no log-odds.
    prob: float32 occupancy probabilities, NaN where never observed, row 0 = lowest y."""
    ext = bounds if bounds is not None else grids.extent_cells(k)
    if ext is None:
        return np.full((1, 1), np.nan, dtype=np.float32), (0.0, 0.0)
    i0, j0, i1, j1 = (int(v) for v in ext)
    w, h = i1 - i0, j1 - j0
    counting = model == "counting" or not grids.log_odds
    visits = grids.window(k, i0, j0, w, h, VISITS)
    seen = visits > 0
    # crop to the observed cells first (their bounds from the rows and columns that hold any, not from the
    # index of every observed cell: two int64 per cell on a map of tens of millions of cells)
    rows, cols = np.flatnonzero(seen.any(axis=1)), np.flatnonzero(seen.any(axis=0))
    if rows.size:
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        i, j = i0 + c0, j0 + r0
    else:
        i, j, r0, r1, c0, c1 = i0, j0, 0, h, 0, w
    seen = seen[r0:r1, c0:c1].copy()         # copies: the whole window's arrays go
    visits = visits[r0:r1, c0:c1].copy() if counting else None
    if counting:
        hits = grids.window(k, i, j, c1 - c0, r1 - r0, HITS)
        with np.errstate(invalid="ignore", divide="ignore"):
            prob = np.divide(hits, visits, out=hits)
    else:
        prob = grids.window(k, i, j, c1 - c0, r1 - r0, LO)
        probability(prob, out=prob)
    prob[~seen] = np.nan
    return prob, (i * grids.resolution, j * grids.resolution)


QUALITY_CHUNK = 1 << 20     # cells a step of map_quality


def map_quality(prob: np.ndarray, occupied=OCCUPIED_THRESH, free=FREE_THRESH) -> dict:
    """Share of observed cells that are confidently occupied / free, and the mean cell entropy (bits); in
    chunks of cells, so that a map of tens of millions of cells costs no float64 copies of itself."""
    prob = np.atleast_2d(prob)
    step = max(1, QUALITY_CHUNK // max(prob.shape[1], 1))      # rows a chunk: views, also of a cropped map
    n = n_occ = n_free = n_conf = 0
    ent = 0.0
    for a in range(0, prob.shape[0], step):
        chunk = prob[a:a + step]
        known = chunk[np.isfinite(chunk)]
        p = np.clip(known.astype(np.float64), 1e-6, 1 - 1e-6)
        ent += float(np.sum(-(p * np.log2(p) + (1 - p) * np.log2(1 - p))))
        occ, free_ = known > occupied, known < free
        n += known.size
        n_occ += int(occ.sum())
        n_free += int(free_.sum())
        n_conf += int((occ | free_).sum())
    if n == 0:
        return {"observed_cells": 0}
    return {
        "observed_cells": int(n),
        "occupied_fraction": n_occ / n,
        "free_fraction": n_free / n,
        "confident_fraction": n_conf / n,
        "mean_entropy_bits": ent / n,
    }


def thumbnail(grids: GridSet, k: int, max_px: int, model: str = "logodds", canvas=None):
    """A small 8-bit picture of map k for viewers, straight from the tiles: (image, origin_xy, metres per pixel).

    The map's tile extent is cut into factor x factor blocks of cells (factor = the smallest that keeps the
    longer side within ``max_px``); a pixel shows the most occupied observed cell of its block in the
    map_server grey scale (255 (1 - p), at most 254), 205 where the block was never observed. Row 0 = lowest y.
    Maps that keep no log-odds are shown by the counting model. ``canvas`` = (i0, j0, size, f): a picture of
    size x size pixels of f x f cells each from cell (i0, j0) instead of the map's own extent.
    """
    if canvas is not None:
        i0, j0, size, f = (int(v) for v in canvas)
        w = h = size * f
    else:
        ext = grids.extent_cells(k)
        if ext is None:
            return np.full((1, 1), 205, dtype=np.uint8), (0.0, 0.0), grids.resolution
        i0, j0, i1, j1 = (int(v) for v in ext)
        w, h = i1 - i0, j1 - j0
        f = max(1, -(-max(w, h) // max_px)) if max_px > 0 else 1
    out = np.empty((-(-h // f), -(-w // f)), dtype=np.uint8)
    _thumbnail(grids.view(k), grids.lo, (i0, j0, w, h, f), model == "counting" or not grids.log_odds, out)
    return out, (i0 * grids.resolution, j0 * grids.resolution), grids.resolution * f


@njit(cache=True)
def _thumbnail(grid, lo, window, counting, out):
    """The picture of :func:`thumbnail` of the map ``grid`` (its log-odds ``lo``) over the cells ``window`` =
    (i0, j0, w, h, f): w x h cells from (i0, j0), f x f cells a pixel."""
    pool, _, table, tox, toy, tshift, _ = grid
    i0, j0, w, h, f = window
    m = (1 << tshift) - 1
    best = np.full(out.shape, -np.inf)
    for r in range(h):
        j = j0 + r
        rr = r // f
        for c in range(w):
            i = i0 + c
            t = tile_of(table, tox, toy, tshift, i, j)
            if t < 0:
                continue
            vis = np.float64(pool[t, j & m, i & m, VISITS])
            if vis <= 0:
                continue
            v = np.float64(pool[t, j & m, i & m, HITS]) / vis if counting else np.float64(lo[t, j & m, i & m])
            if v > best[rr, c // f]:
                best[rr, c // f] = v
    for a in range(out.shape[0]):
        for b in range(out.shape[1]):
            v = best[a, b]
            if v == -np.inf:
                out[a, b] = 205
            else:
                p = v if counting else 1.0 - 1.0 / (1.0 + math.exp(v))
                g = np.rint(255.0 * (1.0 - p))
                out[a, b] = np.uint8(min(max(g, 0.0), 254.0))
