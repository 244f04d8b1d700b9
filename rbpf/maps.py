"""Dense map export from a GridSet (probabilities for the outputs) and map-quality figures."""

from __future__ import annotations

import numpy as np

from rbpf.grid import GridSet
from scanmatch.tiles import HITS, LO, VISITS


def dense_map(grids: GridSet, k: int = 0, model: str = "logodds", bounds=None):
    """(prob, origin_xy) of map k over its observed tiles (or ``bounds`` = (i0, j0, i1, j1) cells).
    prob: float32 occupancy probabilities, NaN where never observed, row 0 = lowest y."""
    ext = bounds if bounds is not None else grids.extent_cells(k)
    if ext is None:
        return np.full((1, 1), np.nan, dtype=np.float32), (0.0, 0.0)
    i0, j0, i1, j1 = (int(v) for v in ext)
    w, h = i1 - i0, j1 - j0
    visits = grids.window(k, i0, j0, w, h, VISITS)
    if model == "counting":
        hits = grids.window(k, i0, j0, w, h, HITS)
        with np.errstate(invalid="ignore", divide="ignore"):
            prob = hits / visits
    else:
        lo = grids.window(k, i0, j0, w, h, LO)
        prob = 1.0 - 1.0 / (1.0 + np.exp(lo))
    prob = prob.astype(np.float32)
    prob[visits <= 0] = np.nan
    # crop to the observed cells
    obs = np.nonzero(visits > 0)
    if obs[0].size:
        r0, r1 = obs[0].min(), obs[0].max() + 1
        c0, c1 = obs[1].min(), obs[1].max() + 1
        prob = prob[r0:r1, c0:c1]
        i0 += c0
        j0 += r0
    return prob, (i0 * grids.resolution, j0 * grids.resolution)


def map_quality(prob: np.ndarray, occupied=0.65, free=0.196) -> dict:
    """Share of observed cells that are confidently occupied / free, and the mean cell entropy (bits)."""
    known = prob[np.isfinite(prob)]
    if known.size == 0:
        return {"observed_cells": 0}
    p = np.clip(known.astype(np.float64), 1e-6, 1 - 1e-6)
    ent = -(p * np.log2(p) + (1 - p) * np.log2(1 - p))
    return {
        "observed_cells": int(known.size),
        "occupied_fraction": float(np.mean(known > occupied)),
        "free_fraction": float(np.mean(known < free)),
        "confident_fraction": float(np.mean((known > occupied) | (known < free))),
        "mean_entropy_bits": float(ent.mean()),
    }
