"""The forward model's map as rbpf map and rbpf run use it (:mod:`rbpf.forward`): built from the known-pose
mapper's grid and the scans, the map file's cells, the scan matcher's cell states for the refinement, and the
residuals (each scan's log-likelihood under the map, the beams it explains worst)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from rbpf.forward import ForwardMap, Rays, collect_rays, forward_map_from
from rbpf.occupancy import FREE_THRESH, OCCUPIED_THRESH
from scanmatch.tiles import HITS, MX, MY, STATE


class Built(NamedTuple):
    prob: np.ndarray           # the map to write: 1 occupied, 0 free, NaN unknown
    origin: tuple
    fm: ForwardMap
    rays: Rays
    info: dict                 # for metrics.json


def build(grids, scans, poses, cfg) -> Built:
    """The forward map over map 0 of ``grids`` (the inverse model's map of the same scans), from ``scans[k]``
    at ``poses[k]``; with the figures that compare it with the inverse map under the same beam model."""
    import time

    from rbpf.maps import dense_map

    t0 = time.perf_counter()
    prob, origin = dense_map(grids, 0)
    with np.errstate(invalid="ignore"):           # NaN (never observed) compares False: neither
        inverse_occ = prob > OCCUPIED_THRESH
        # free: where the inverse map calls the cell free, or its wall the forward map takes away; the rest
        # (never seen, crossed only by no-return rays past a wall, or little evidence either way) stays unknown
        free = prob < FREE_THRESH
    free |= inverse_occ
    observed = int(np.count_nonzero(np.isfinite(prob)))
    shape = prob.shape
    del prob                                      # the map of floats goes before the forward map's index is made
    rays = collect_rays(scans, np.asarray(poses, dtype=np.float64), cfg.maxRange, cfg.maxUrange)
    fm = forward_map_from(inverse_occ, observed, origin, cfg.delta, rays, cfg.maxUrange)
    out = np.full(shape, np.nan, dtype=np.float32)
    out[free] = 0.0
    del free
    out[fm.occ] = 1.0
    m = fm.model
    info = {
        "beam_model": {"w_hit": m.w_hit, "w_short": m.w_short, "w_max": m.w_max, "w_rand": m.w_rand,
                       "sigma_m": m.sigma, "lambda_short": m.lam, "z_max_m": m.z_max, "p_return": m.p_ret,
                       "fitted": "by expectation maximisation against the inverse map, then against the map "
                                 "optimised with that fit"},
        "l0": fm.l0, "l0_from": "log-odds of the inverse map's share of occupied cells among its observed ones",
        "beams": int(rays.z.shape[0]), "candidate_cells": fm.candidates, "incidences": fm.incidences,
        "sweeps": len(fm.flips), "flips": fm.flips, "converged": bool(fm.flips and fm.flips[-1] == 0),
        "objective": {"start": fm.objective[0], "end": fm.objective[-1]},
        "inverse_map": {"loglik": float(fm.loglik_start.sum()),
                        "endpoints_on_occupied": endpoint_share(rays, inverse_occ, origin, cfg.delta),
                        "occupied_cells": int(inverse_occ.sum())},
        "forward_map": {"loglik": float(fm.loglik.sum()),
                        "endpoints_on_occupied": endpoint_share(rays, fm.occ, origin, cfg.delta),
                        "occupied_cells": int(fm.occ.sum())},
        "seconds": time.perf_counter() - t0,
    }
    return Built(out, origin, fm, rays, info)


def endpoint_share(rays: Rays, occ, origin, res) -> float:
    """The share of the hits' end points that fall in an occupied cell of ``occ`` (cell (0, 0) at origin)."""
    hit = ~rays.noret
    if not hit.any():
        return 0.0
    i = np.floor((rays.ox[hit] + rays.z[hit] * rays.dx[hit]) / res).astype(np.int64) - int(round(origin[0] / res))
    j = np.floor((rays.oy[hit] + rays.z[hit] * rays.dy[hit]) / res).astype(np.int64) - int(round(origin[1] / res))
    ok = (i >= 0) & (j >= 0) & (i < occ.shape[1]) & (j < occ.shape[0])
    return float(occ[j[ok], i[ok]].sum() / hit.sum())


@njit(cache=True)
def _restate(grid, i0, j0, occ):
    pool, _, table, tox, toy, shift, _ = grid
    m = (1 << shift) - 1
    for j in range(occ.shape[0]):
        for i in range(occ.shape[1]):
            gi, gj = i0 + i, j0 + j
            tx, ty = (gi >> shift) - tox, (gj >> shift) - toy
            if tx < 0 or ty < 0 or ty >= table.shape[0] or tx >= table.shape[1] or table[ty, tx] < 0:
                continue
            t = table[ty, tx]
            if occ[j, i]:
                pool[t, gj & m, gi & m, STATE] = 2
                if pool[t, gj & m, gi & m, HITS] == 0:      # no hit to take the mean of: the cell's centre
                    pool[t, gj & m, gi & m, MX] = 128
                    pool[t, gj & m, gi & m, MY] = 128
            else:
                pool[t, gj & m, gi & m, STATE] = 0


def restate(grids, built: Built) -> None:
    """The scan matcher's cell states of map 0 of ``grids`` from the forward map: its occupied cells are the
    ones a beam may match (the refinement then matches against the forward map)."""
    res = grids.resolution
    _restate(grids.view(0), int(round(built.origin[0] / res)), int(round(built.origin[1] / res)), built.fm.occ)


def write_residuals(out_dir, built: Built, stamps, resolution, worst_share=0.01) -> dict:
    """``residuals.txt``: per scan of the map, its stamp, the log-likelihood of its beams under the final map,
    the number of beams, their mean and the worst; ``residuals.png``: the map with the end points of the beams
    it explains worst (the ``worst_share`` lowest log-likelihoods; a no-return where the map says a wall was
    within range drawn where the map puts it)."""
    import os

    from rbpf.outputs import atomic_open
    from rbpf.plots import residual_plot

    fm, rays = built.fm, built.rays
    n = len(stamps)
    total = np.bincount(rays.scan, weights=fm.loglik, minlength=n)[:n]
    count = np.bincount(rays.scan, minlength=n)[:n]
    worst = np.full(n, np.inf)
    np.minimum.at(worst, rays.scan, fm.loglik)
    with atomic_open(os.path.join(out_dir, "residuals.txt")) as f:
        f.write("# stamp loglik beams mean_loglik worst_loglik (nats; the beam model of metrics.json forward_model)\n")
        for k in range(n):
            mean = total[k] / count[k] if count[k] else 0.0
            f.write(f"{stamps[k]} {total[k]:.3f} {count[k]} {mean:.4f} {worst[k] if count[k] else 0.0:.4f}\n")
    k = max(1, int(worst_share * fm.loglik.shape[0]))
    bad = np.argsort(fm.loglik)[:k]
    dist = np.where(rays.noret[bad] & np.isfinite(fm.zstar[bad]), fm.zstar[bad], rays.z[bad])
    xs = rays.ox[bad] + dist * rays.dx[bad]
    ys = rays.oy[bad] + dist * rays.dy[bad]
    title = (f"the {k} beams of {fm.loglik.shape[0]} the map explains worst (red: readings, blue: no-returns "
             f"where the map has a wall); mean log-likelihood {fm.loglik.mean():.3f} a beam")
    residual_plot(os.path.join(out_dir, "residuals.png"), built.prob, built.origin, resolution,
                  xs[~rays.noret[bad]], ys[~rays.noret[bad]], xs[rays.noret[bad]], ys[rays.noret[bad]], title)
    worst_scans = np.argsort(total / np.maximum(count, 1))[:5]
    return {"worst_scans": [{"stamp": stamps[int(s)], "mean_loglik": float(total[s] / max(count[s], 1))}
                            for s in worst_scans]}
