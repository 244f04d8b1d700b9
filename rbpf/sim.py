"""The simulator: a 2D world of wall segments, a robot driving loops, a ray-cast laser with range noise and
no-return readings, odometry with noise and systematic drift. Writes a CARMEN log and its ground truth.

Outputs in DIR: ``sim.clf`` (or ``sim.clf.gz``; ODOM at 20 Hz, FLASER at 5 Hz), ``ground_truth.txt``
(``t x y theta`` at every scan), ``relations.txt`` (benchmark format ``t1 t2 x y z roll pitch yaw``),
``walls.txt`` (``x1 y1 x2 y2`` per segment), ``ground_truth_map.pgm/.yaml/.png/.npy`` (the walls rasterised
at ``delta``: occupied 1, free 0 inside the outer wall), ``observed_walls.npy`` (global cell indices (i, j)
at ``delta`` of every noiseless beam end point, the wall cells a perfect map must show).
"""

from __future__ import annotations

import gzip
import math
import os
from dataclasses import dataclass

import numpy as np

from rbpf.poses import compose, relative

NO_RETURN = 81.91


@dataclass(frozen=True)
class SimConfig:
    seed: int = 0
    loops: int = 2
    beams: int = 181
    fov_deg: float = 180.0
    angle_min_deg: float | None = None   # default -fov/2
    increment_sign: int = 1              # -1: beams listed clockwise (laser upside down)
    max_range: float = 30.0
    range_noise: float = 0.01
    dropout: float = 0.01               # probability of a spurious no-return
    speed: float = 0.5                  # m/s
    turn_rate: float = 0.6              # rad/s
    scan_hz: float = 5.0
    odom_hz: float = 20.0
    odom_noise: bool = True
    trans_scale: float = 1.03           # systematic drift
    rot_scale: float = 1.025
    rot_bias: float = 0.01              # rad per metre driven
    trans_sigma: float = 0.02           # noise per metre
    rot_sigma: float = 0.02             # rad per rad turned
    mount: tuple = (0.0, 0.0, 0.0)      # laser in the robot frame
    delta: float = 0.05
    t0: float = 1000.0
    offset: tuple = (0.0, 0.0)           # shift of the whole world (walls at whole metres lie on cell edges)
    world: str = "ring"                  # "ring", "corridor" (a 60 m loop of plain 2 m corridors), "hall" (40 x 30 m),
                                         # "partitions" (30 x 18 m, thin walls seen from both sides)
    robotlaser: bool = False             # write ROBOTLASER1 lines even for a 180-degree laser
    range_field: float | None = None     # the max_range field of ROBOTLASER1 lines (default max_range)
    no_return_codes: tuple = (NO_RETURN,)   # a no-return reading is one of these, drawn at random
    odom_lag: float = 0.0                # s: the odometry logged at time t is the one of t - odom_lag (negative:
                                         # it runs ahead of the laser), in steps of the odometry's period


WAYPOINTS = {
    "ring": [(3.0, 2.5), (21.0, 2.5), (21.0, 13.5), (3.0, 13.5)],
    "corridor": [(1.0, 1.0), (59.0, 1.0), (59.0, 11.0), (1.0, 11.0)],
    "hall": [(5.0, 5.0), (35.0, 5.0), (35.0, 25.0), (5.0, 25.0)],
    "partitions": [(4.0, 4.5), (26.0, 4.5), (26.0, 13.5), (4.0, 13.5)],
}


def world_segments(offset=(0.0, 0.0), world: str = "ring") -> np.ndarray:
    """The walls (metres) of ``world``, shifted by ``offset``: "ring", a ring corridor round a central block
    with pillars and wall stubs; "corridor", a 60 x 12 m loop of 2 m corridors with nothing on their walls (the
    matcher cannot tell where along a corridor it is); "hall", a 40 x 30 m hall with six pillars; "partitions", a 30 x 18 m hall whose thin, slanted walls the robot
    sees from both sides."""
    segs = []

    def box(x0, y0, x1, y1):
        segs.extend([(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)])

    if world == "corridor":
        box(0.0, 0.0, 60.0, 12.0)
        box(2.0, 2.0, 58.0, 10.0)
        return _shifted(segs, offset)
    if world == "hall":
        box(0.0, 0.0, 40.0, 30.0)
        for cx, cy in ((12.0, 12.0), (28.0, 12.0), (12.0, 18.0), (28.0, 18.0), (20.0, 9.0), (20.0, 21.0)):
            box(cx - 0.3, cy - 0.3, cx + 0.3, cy + 0.3)
        return _shifted(segs, offset)
    if world == "partitions":
        box(0.0, 0.0, 30.0, 18.0)
        # thin walls (no thickness) the robot sees from both sides, slanted against the grid
        segs.extend([(7.0, 8.7, 23.0, 9.4), (9.0, 0.0, 10.0, 2.2), (20.0, 18.0, 19.2, 15.9),
                     (0.0, 11.0, 2.1, 10.3), (30.0, 6.0, 27.9, 6.9), (15.0, 11.6, 16.4, 12.3)])
        return _shifted(segs, offset)
    if world != "ring":
        raise ValueError(f"unknown world {world!r}: 'ring', 'corridor', 'hall' or 'partitions'")

    box(0.0, 0.0, 24.0, 16.0)
    box(6.0, 5.0, 18.0, 11.0)
    for x in (4.0, 9.5, 14.0, 19.5):          # stubs on the outer walls
        segs.append((x, 0.0, x, 0.7))
        segs.append((x + 1.3, 16.0, x + 1.3, 15.2))
    for y in (3.5, 8.0, 12.0):
        segs.append((0.0, y, 0.8, y))
        segs.append((24.0, y + 1.0, 23.3, y + 1.0))
    for cx, cy in ((11.0, 2.2), (16.5, 3.3), (21.0, 7.0), (13.0, 13.8), (7.5, 13.0), (2.8, 9.5)):
        box(cx - 0.2, cy - 0.2, cx + 0.2, cy + 0.2)
    for x in (8.0, 12.0, 16.0):                # niches in the central block
        segs.append((x, 5.0, x, 4.4))
        segs.append((x + 1.0, 11.0, x + 1.0, 11.6))
    return _shifted(segs, offset)


def _shifted(segs, offset):
    segs = np.array(segs, dtype=np.float64) + np.array([offset[0], offset[1], offset[0], offset[1]])
    return np.round(segs, 4)   # exactly what walls.txt holds


def raycast(segs: np.ndarray, ox: float, oy: float, dirs: np.ndarray, max_range: float) -> np.ndarray:
    """Distance along each unit direction (B, 2) from (ox, oy) to the nearest segment; inf for none."""
    p = np.array([ox, oy])
    a = segs[:, 0:2]
    e = segs[:, 2:4] - a
    d = dirs[:, None, :]
    w = a[None, :, :] - p
    den = d[..., 0] * e[None, :, 1] - d[..., 1] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        u = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / den
    ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
    t = np.where(ok, t, np.inf)
    r = t.min(axis=1)
    r[r > max_range] = np.inf
    return r


def _path(cfg: SimConfig):
    """True poses at the odometry rate: drive round the ring, turning in place at the corners."""
    ox, oy = cfg.offset
    wps = [(x + ox, y + oy) for x, y in WAYPOINTS[cfg.world]]
    dt = 1.0 / cfg.odom_hz
    x, y, th = wps[0][0], wps[0][1], 0.0
    poses = [(x, y, th)]
    seq = []
    for _ in range(cfg.loops):
        seq.extend(wps[1:] + wps[:1])
    for wx, wy in seq:
        goal = math.atan2(wy - y, wx - x)
        dth = (goal - th + math.pi) % (2 * math.pi) - math.pi
        n = max(1, int(abs(dth) / (cfg.turn_rate * dt)))
        for k in range(n):
            poses.append((x, y, th + dth * (k + 1) / n))
        th = th + dth
        dist = math.hypot(wx - x, wy - y)
        n = max(1, int(dist / (cfg.speed * dt)))
        x0, y0 = x, y
        for k in range(n):
            # a gentle weave so the heading is never constant for long
            f = (k + 1) / n
            poses.append((x0 + f * (wx - x0), y0 + f * (wy - y0), th))
        x, y = wx, wy
    return np.array(poses)


def _odometry(cfg: SimConfig, truth, rng):
    """The odometry: the true increments integrated with drift and noise, shifted in time by odom_lag."""
    odom = np.empty_like(truth)
    odom[0] = truth[0]
    for k in range(1, len(truth)):
        d = relative(truth[k - 1], truth[k])
        trans = math.hypot(d[0], d[1])
        if cfg.odom_noise:
            d = d.copy()
            d[0] = d[0] * cfg.trans_scale + rng.normal(0, cfg.trans_sigma * math.sqrt(max(trans, 1e-9)) * 0.3)
            d[1] = d[1] + rng.normal(0, cfg.trans_sigma * math.sqrt(max(trans, 1e-9)) * 0.1)
            d[2] = (d[2] * cfg.rot_scale + cfg.rot_bias * trans
                    + rng.normal(0, cfg.rot_sigma * math.sqrt(abs(d[2]) + 1e-12) * 0.3 + 0.002 * trans))
        odom[k] = compose(odom[k - 1], d)
    if cfg.odom_lag:
        shift = int(round(-cfg.odom_lag / (1.0 / cfg.odom_hz)))
        odom = odom[np.clip(np.arange(len(odom)) + shift, 0, len(odom) - 1)]
    return odom


def _write_relations(out_dir, rng, stamps, gt):
    """relations.txt: every scan with the one 5 scans on (every third), and random pairs; the pairs."""
    m = len(stamps)
    pairs = [(i, i + 5) for i in range(0, m - 5, 3)]
    for _ in range(max(50, m // 4)):
        i, j = sorted(rng.choice(m, 2, replace=False))
        pairs.append((int(i), int(j)))
    with open(os.path.join(out_dir, "relations.txt"), "w") as f:
        for i, j in pairs:
            d = relative(gt[i], gt[j])
            f.write(f"{stamps[i]} {stamps[j]} {d[0]:.6f} {d[1]:.6f} 0.000000 0.000000 0.000000 {d[2]:.6f}\n")
    return pairs


def simulate(out_dir, cfg: SimConfig = SimConfig(), gzip_log: bool = False) -> dict:
    rng = np.random.default_rng(cfg.seed)
    os.makedirs(out_dir, exist_ok=True)
    segs = world_segments(cfg.offset, cfg.world)
    truth = _path(cfg)
    odom = _odometry(cfg, truth, rng)
    dt = 1.0 / cfg.odom_hz
    every = int(round(cfg.odom_hz / cfg.scan_hz))
    n = cfg.beams
    fov = math.radians(cfg.fov_deg)
    step = fov / (n - 1) if cfg.fov_deg < 360 else fov / n
    amin = math.radians(cfg.angle_min_deg) if cfg.angle_min_deg is not None else -0.5 * (n - 1) * step
    angles = amin + cfg.increment_sign * step * np.arange(n)
    mount = np.array(cfg.mount, dtype=np.float64)
    name = "sim.clf.gz" if gzip_log else "sim.clf"
    log_path = os.path.join(out_dir, name)
    opener = (lambda p: gzip.open(p, "wt", compresslevel=9)) if gzip_log else (lambda p: open(p, "w"))
    gt_lines, stamps, gt_poses = [], [], []
    observed = set()
    is_flaser = (abs(cfg.fov_deg - 180.0) < 1e-9 and cfg.increment_sign == 1 and cfg.angle_min_deg is None
                 and n % 2 == 1 and not cfg.robotlaser)
    field = cfg.max_range if cfg.range_field is None else cfg.range_field
    codes = np.asarray(cfg.no_return_codes, dtype=np.float64)
    with opener(log_path) as f:
        f.write("# rbpf simulator log\n# message formats: PARAM ODOM FLASER ROBOTLASER1\n")
        f.write(f"PARAM robot_frontlaser_offset {mount[0]:.6f} nohost 0\n")
        for k in range(len(truth)):
            t = cfg.t0 + k * dt
            f.write(f"ODOM {odom[k,0]:.6f} {odom[k,1]:.6f} {odom[k,2]:.6f} 0 0 0 {t:.6f} sim {t - cfg.t0:.6f}\n")
            if k % every != every // 2:
                continue
            lp = compose(truth[k], mount)
            dirs = np.stack([np.cos(lp[2] + angles), np.sin(lp[2] + angles)], axis=1)
            r_true = raycast(segs, lp[0], lp[1], dirs, cfg.max_range)
            hit = np.isfinite(r_true)
            ex = lp[0] + r_true[hit] * dirs[hit, 0]
            ey = lp[1] + r_true[hit] * dirs[hit, 1]
            for i, j in zip(np.floor(ex / cfg.delta).astype(int), np.floor(ey / cfg.delta).astype(int)):
                observed.add((i, j))
            r = r_true + rng.normal(0, cfg.range_noise, n)
            miss = ~hit | (rng.random(n) < cfg.dropout)
            r[miss] = codes[rng.integers(0, codes.size, int(miss.sum()))] if codes.size > 1 else codes[0]
            ts = f"{t + 0.0005:.6f}"
            lo = compose(odom[k], mount)
            rtxt = " ".join(f"{v:.3f}" for v in r)
            if is_flaser:
                f.write(f"FLASER {n} {rtxt} {lo[0]:.6f} {lo[1]:.6f} {lo[2]:.6f} {odom[k,0]:.6f} {odom[k,1]:.6f} "
                        f"{odom[k,2]:.6f} {ts} sim {t - cfg.t0:.6f}\n")
            else:
                res = cfg.increment_sign * step
                f.write(f"ROBOTLASER1 0 {amin:.9f} {fov:.9f} {res:.9f} {field:.3f} 0.01 0 {n} {rtxt} 0 "
                        f"{lo[0]:.6f} {lo[1]:.6f} {lo[2]:.6f} {odom[k,0]:.6f} {odom[k,1]:.6f} {odom[k,2]:.6f} "
                        f"0 0 1 1 0 {ts} sim {t - cfg.t0:.6f}\n")
            stamps.append(ts)
            gt_poses.append(truth[k])
            gt_lines.append(f"{ts} {truth[k,0]:.6f} {truth[k,1]:.6f} {truth[k,2]:.6f}\n")
    with open(os.path.join(out_dir, "ground_truth.txt"), "w") as f:
        f.writelines(gt_lines)
    m = len(stamps)
    pairs = _write_relations(out_dir, rng, stamps, np.array(gt_poses))
    np.savetxt(os.path.join(out_dir, "walls.txt"), segs, fmt="%.4f")
    _write_truth_map(out_dir, segs, cfg.delta)
    np.save(os.path.join(out_dir, "observed_walls.npy"), np.array(sorted(observed), dtype=np.int64))
    return {"log": log_path, "scans": m, "relations": len(pairs), "delta": cfg.delta}


def _write_truth_map(out_dir, segs, delta):
    from rbpf.outputs import write_map

    lo = np.floor(segs[:, [0, 1]].min(axis=0).clip(max=segs[:, [2, 3]].min(axis=0)) / delta).astype(int) - 2
    hi = np.floor(np.maximum(segs[:, [0, 1]].max(axis=0), segs[:, [2, 3]].max(axis=0)) / delta).astype(int) + 3
    w, h = hi - lo
    prob = np.zeros((h, w), dtype=np.float32)
    for x0, y0, x1, y1 in segs:
        t = np.linspace(0.0, 1.0, int(np.hypot(x1 - x0, y1 - y0) / (delta / 10)) + 2)
        ii = np.floor((x0 + t * (x1 - x0)) / delta).astype(int) - lo[0]
        jj = np.floor((y0 + t * (y1 - y0)) / delta).astype(int) - lo[1]
        prob[jj, ii] = 1.0
    write_map(out_dir, prob, (lo[0] * delta, lo[1] * delta), delta, name="ground_truth_map")
