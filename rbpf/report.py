"""What a run reports in metrics.json beside its outputs: the particles' ancestry and the depletion warning,
the odometry's checks, the ranges, and the filter's figures."""

from __future__ import annotations

import os

import numpy as np

DEPLETION_DEPTH = 10     # distinct ancestors counted this many updates back
DEPLETION_WARN = 50      # warn when they stay at one for this many updates


def longest_run(values, target) -> tuple:
    """(length, start index) of the longest run of ``target`` in ``values``."""
    best, start, run, s0 = 0, 0, 0, 0
    for i, v in enumerate(values):
        if v == target:
            if run == 0:
                s0 = i
            run += 1
            if run > best:
                best, start = run, s0
        else:
            run = 0
    return best, start


def ancestry(anc) -> tuple:
    """(the ancestors' summary, the depletion warning or None) of the distinct-ancestor counts per update."""
    run, start = longest_run(anc, 1)
    depletion = None
    if run >= DEPLETION_WARN:
        depletion = (f"particle depletion: all particles descended from one ancestor {DEPLETION_DEPTH} updates "
                     f"back for {run} consecutive updates (from update {start}); more particles or a higher "
                     f"ogain keep more hypotheses")
    summary = {"depth": DEPLETION_DEPTH, "mean": float(np.mean(anc)) if anc else 0.0,
               "min": int(min(anc)) if anc else 0, "updates_with_one": int(sum(a == 1 for a in anc)),
               "longest_run_of_one": run}
    return summary, depletion


def still_odometry(cfg, od, updates):
    """The warning for a log whose odometry never moves (the filter then hardly updates), or None."""
    if cfg.uses_wheels and len(od) > 1 and not np.any(np.abs(od - od[0]) > 1e-9):
        return (f"the log's odometry never moves ({len(od)} scans at one pose), so the filter updated "
                f"{updates} time(s); for a log without odometry use --odometry none")
    return None


def lag_report(cfg, estimate) -> dict:
    if estimate is not None:
        return dict(estimate.as_dict(), applied=cfg.odomLag)
    return {"applied": cfg.odomLag, "why": "set by the configuration" if cfg.odomLag else "not measured"}


def run_metrics(job, st, best, loops_info, info, quality) -> dict:
    """metrics.json of ``rbpf run`` (its wall time is added when the outputs are written)."""
    pf, cfg = st["pf"], job.cfg
    ne = st["neff"]
    anc, depletion = ancestry(st["ancestors"])
    tiles = max(pf.grids.peak_in_use, pf.tiles_peak_before)   # over the restarts on corrected paths
    return {
        "odometry_warning": still_odometry(cfg, st["odom"], pf.updates) or job.odometry_note,
        "ancestors": anc,
        "depletion_warning": depletion,
        "odometry_jumps": st["jumps"],
        "odometry_lag": lag_report(cfg, job.lag),
        "loop_closure": loops_info,
        "ranges": {"maxRange": cfg.maxRange, "maxUrange": cfg.maxUrange,
                   "why": "; ".join(job.range_notes) or "set by the configuration"},
        "log": job.log, "scans": len(st["stamps"]), "updates": pf.updates, "resamplings": pf.resamplings,
        "particles": pf.n, "best_particle": best, "matching": cfg.matching(),
        "neff": {"mean": float(ne.mean()), "min": float(ne.min()), "last": float(ne[-1])} if ne.size else {},
        "mean_match_score": float(st["scores"].mean()) if st["scores"].size else 0.0,
        "read": st["stats"].as_dict(), "map": info, "map_quality": quality,
        "loop_closure_online": (None if job.online is None else job.online.summary()) or job.online_note,
        "refinement": job.refinement,
        "tiles_peak": tiles, "tile_bytes": pf.grids.tile_bytes,
        "maps_mb_peak": tiles * pf.grids.tile_bytes / 2**20, "stages_s": dict(pf.times),
        "interrupted": job.interrupted,
        # every log whose scans the trajectory covers, in order (a run continuing this one reads them again)
        "logs": ([] if job.previous is None else job.previous.logs) + [os.path.abspath(job.log)],
        "continued": None if job.previous is None else job.start_info,
    }
