"""After the filter: the trajectory of every scan from the best path, the map along a trajectory, and the
refinement of a trajectory against a map."""

from __future__ import annotations

import numpy as np

from rbpf.poses import wrap
from rbpf.prepare import sensor_model
from rbpf.scanstore import scan_source


def compose_trajectory(update_scans, update_poses, odom):
    """A pose for every scan: the pose at the last update composed with the odometry increment since."""

    n = odom.shape[0]
    out = np.empty((n, 3))
    u = np.searchsorted(update_scans, np.arange(n), side="right") - 1
    u = np.maximum(u, 0)
    base = update_poses[u]
    ob = odom[update_scans[u]]
    c, s = np.cos(ob[:, 2]), np.sin(ob[:, 2])
    dx, dy = odom[:, 0] - ob[:, 0], odom[:, 1] - ob[:, 1]
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    dt = odom[:, 2] - ob[:, 2]
    cb, sb = np.cos(base[:, 2]), np.sin(base[:, 2])
    out[:, 0] = base[:, 0] + cb * lx - sb * ly
    out[:, 1] = base[:, 1] + sb * lx + cb * ly
    out[:, 2] = [wrap(v) for v in base[:, 2] + dt]
    return out


def map_along(scans, cfg, poses, skip_bad_lines=False, log_odds=True):
    """One map with every scan (a log path, read in order, or an iterable of scans) integrated at
    ``poses[k]`` (``log_odds=False``: a map to match against, without log-odds)."""
    from rbpf.grid import GridSet
    from rbpf.mapper import integrate_scan

    grids = GridSet(1, cfg.delta, cfg.tileShift, prior=cfg.lPrior, log_odds=log_odds, occ_thr=cfg.fullnessThreshold)
    model = sensor_model(cfg)
    which = np.zeros(1, dtype=np.int64)
    poses = np.asarray(poses, dtype=np.float64)
    for k, scan in enumerate(scan_source(scans, cfg, skip_bad_lines)):
        if k >= poses.shape[0]:
            break
        integrate_scan(grids, which, poses[k][None], scan.laser_pose, scan.ranges, scan.angles, model)
    return grids


# refinement climbs: one beam in 4 while the score is smoothed (as accurate as every beam, a fifth faster)
REFINE_COARSE = 4


def refine_trajectory(grids, scans, traj, cfg, model, skip_bad_lines=False, batch: int = 512, report=None,
                      gate=None):
    """Every scan matched against the final map (map 0 of ``grids``) by the hill climb, starting from its
    pose in ``traj``; a scan whose match fails, or moves further than ``gate`` (m, rad; None: rbpf.refine's
    GATE_XY, GATE_THETA), keeps its pose. ``report``: a dict that gets what became of the scans
    (:func:`refine_summary`).

    The start is a pose the filter has matched already (to a few centimetres), so the climb starts at half
    the filter's steps with one halving fewer: the same finest step, a third fewer evaluations, and no loss
    of accuracy. It is the whole climb whatever ``fitIterations`` says: these climbs set the trajectory's
    last millimetres, which the fit does not reach (docs/design.md)."""
    import numba

    from rbpf.filter import CLIMB_GROUPS_PER_THREAD
    from rbpf.refine import GATE_THETA, GATE_XY, refine_batch
    from scanmatch.optimize import Climb
    from scanmatch.score import Beams, PatchSlots, used_beams

    if grids.occ_thr != cfg.fullnessThreshold:
        raise ValueError(f"the map's cells are occupied above {grids.occ_thr}, the matcher's above "
                         f"{cfg.fullnessThreshold}")
    gate_xy, gate_theta = (GATE_XY, GATE_THETA) if gate is None else map(float, gate)
    out = traj.copy()
    rows = []
    status = np.full(out.shape[0], -1, dtype=np.int8)
    moves = np.zeros((out.shape[0], 2))
    patches = PatchSlots(CLIMB_GROUPS_PER_THREAD * numba.get_num_threads())
    if cfg.iterations >= 1:
        lstep, astep, iterations = 0.5 * cfg.lstep, 0.5 * cfg.astep, cfg.iterations - 1
    else:
        lstep, astep, iterations = cfg.lstep, cfg.astep, cfg.iterations

    def flush(rows):
        if not rows:
            return
        n = max(r[1][0].size for r in rows)
        S = len(rows)
        B = np.zeros((4, S, max(n, 1)))
        counts = np.zeros(S, dtype=np.int64)
        mounts = np.zeros((S, 3))
        idx = np.array([r[0] for r in rows], dtype=np.int64)
        for q, (k, arrs, mount) in enumerate(rows):
            m = arrs[0].size
            counts[q] = m
            for c in range(4):
                B[c, q, :m] = arrs[c]
            mounts[q] = mount
        climb = Climb(float(lstep), float(astep), int(iterations), REFINE_COARSE, 0, 0)
        new, status[idx], moves[idx] = refine_batch(
            grids.view(0), np.ascontiguousarray(out[idx]), Beams(mounts, B[0], B[1], B[2], B[3]), counts,
            cfg.kernelSize, cfg.sigma, cfg.lsigma, climb, cfg.minimumScore, patches.get(max(n, 1)), gate_xy,
            gate_theta)
        out[idx] = new

    for k, scan in enumerate(scan_source(scans, cfg, skip_bad_lines)):
        if k >= out.shape[0]:
            break
        rows.append((k, used_beams(scan.ranges, scan.angles, model.max_range, model.max_urange, cfg.lskip,
                                   cfg.delta), np.asarray(scan.laser_pose, dtype=np.float64)))
        if len(rows) >= batch:
            flush(rows)
            rows = []
    flush(rows)
    if report is not None:
        report.update(refine_summary(status, moves, (gate_xy, gate_theta)))
    return out


def refine_summary(status, moves, gate=None) -> dict:
    """What the refinement did with its scans (``status``: rbpf.refine's codes, -1 for a scan not matched;
    ``gate``: the one it was given, None for rbpf.refine's):
    how many moved, failed their match, climbed beyond the gate or had no beams, and the moves' sizes (the
    accepted ones' median, 99th percentile and largest; the largest rejected by the gate)."""
    from rbpf import refine

    def pct(v, q):
        return float(np.percentile(v, q)) if v.size else 0.0

    ok = status == refine.MOVED
    beyond = status == refine.BEYOND_GATE
    return {
        "scans": int(np.sum(status >= 0)), "moved": int(ok.sum()), "failed": int(np.sum(status == refine.FAILED)),
        "beyond_gate": int(beyond.sum()), "no_beams": int(np.sum(status == refine.NO_BEAMS)),
        "gate": [refine.GATE_XY, refine.GATE_THETA] if gate is None else [float(g) for g in gate],
        "moved_m": [pct(moves[ok, 0], 50), pct(moves[ok, 0], 99), pct(moves[ok, 0], 100)],
        "turned_rad": [pct(moves[ok, 1], 50), pct(moves[ok, 1], 99), pct(moves[ok, 1], 100)],
        "beyond_gate_largest": [pct(moves[beyond, 0], 100), pct(moves[beyond, 1], 100)],
    }


def final_map(scans, cfg, update_scans, update_poses, skip_bad_lines=False):
    """The final map: the scans of the updates (indices ``update_scans``, increasing) integrated once more by
    the known-pose mapper at ``update_poses``, read in one pass over ``scans`` (kept beams or the log)."""
    from rbpf.grid import GridSet
    from rbpf.mapper import integrate_scan

    grids = GridSet(1, cfg.delta, cfg.tileShift, prior=cfg.lPrior, occ_thr=cfg.fullnessThreshold)
    model = sensor_model(cfg)
    pose_of = dict(zip(update_scans.tolist(), update_poses))
    which = np.zeros(1, dtype=np.int64)
    last = int(update_scans[-1])
    for k, scan in enumerate(scan_source(scans, cfg, skip_bad_lines)):
        if k > last:
            break
        p = pose_of.get(k)
        if p is not None:
            integrate_scan(grids, which, p[None], scan.laser_pose, scan.ranges, scan.angles, model)
    return grids
