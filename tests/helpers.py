"""Helpers the test modules share: scenes, a stop flag, map read-outs and wall metrics."""

import math

import numpy as np
from scipy.ndimage import binary_dilation

from rbpf.grid import GridSet
from rbpf.mapper import SensorModel, integrate_scan
from rbpf.outputs import read_map
from rbpf.sim import raycast, world_segments
from scanmatch.optimize import Climb
from scanmatch.score import Patches, patch_workspace
from scanmatch.tiles import HITS, MX, MY, QSCALE, VISITS


# ---- a stop flag -------------------------------------------------------------------------------------
class StopAt:
    """A stop flag that trips at a given scan (as Ctrl-C would)."""

    def __init__(self, at):
        self.at, self.n, self.signal_name = at, 0, None

    def __bool__(self):
        self.n += 1
        if self.n > self.at:
            self.signal_name = "SIGINT"
        return self.signal_name is not None


# ---- map read-outs -----------------------------------------------------------------------------------
def dense_cells(g, k=0):
    """Every observed cell of map k as a dict (i, j) -> [lo, hits, visits, sx, sy] (the reference's order; sx,
    sy: the mean hit offset times the hits, as the reference's sums; lo NaN for maps without log-odds)."""
    out = {}
    t = g.tile_size
    for ty, tx in zip(*np.nonzero(g.tables[k] >= 0)):
        tid = g.tables[k, ty, tx]
        tile = g.pool[tid]
        for a in range(t):
            for b in range(t):
                v = tile[a, b]
                if v[VISITS] > 0:
                    lo = float(g.lo[tid, a, b]) if g.log_odds else math.nan
                    h = float(v[HITS])
                    out[((tx + g.tox) * t + b, (ty + g.toy) * t + a)] = [
                        lo, h, float(v[VISITS]), h * float(v[MX]) / QSCALE * g.resolution,
                        h * float(v[MY]) / QSCALE * g.resolution]
    return out


# ---- walls against the simulator's ---------------------------------------------------------------------
def wall_cells(walls, origin, res, shape):
    gt = np.zeros(shape, dtype=bool)
    i0, j0 = int(round(origin[0] / res)), int(round(origin[1] / res))
    for x0, y0, x1, y1 in walls:
        t = np.linspace(0, 1, int(np.hypot(x1 - x0, y1 - y0) / (res / 10)) + 2)
        ii = np.floor((x0 + t * (x1 - x0)) / res).astype(int) - i0
        jj = np.floor((y0 + t * (y1 - y0)) / res).astype(int) - j0
        ok = (ii >= 0) & (jj >= 0) & (ii < shape[1]) & (jj < shape[0])
        gt[jj[ok], ii[ok]] = True
    return gt


def precision_recall(map_yaml, sim_dir, tolerance=1):
    """The map's walls (cells above p = 0.65) against the simulator's: the share of them within ``tolerance``
    cells of a true wall (precision), and the share of the walls the laser saw within ``tolerance`` cells of
    one of them (recall)."""
    prob, origin, res = read_map(map_yaml)
    occ = np.nan_to_num(prob, nan=0.0) > 0.65
    gt = wall_cells(np.loadtxt(sim_dir / "walls.txt"), origin, res, occ.shape)
    obs = np.load(sim_dir / "observed_walls.npy")
    seen = np.zeros_like(occ)
    i0, j0 = int(round(origin[0] / res)), int(round(origin[1] / res))
    seen[obs[:, 1] - j0, obs[:, 0] - i0] = True
    k = np.ones((2 * tolerance + 1, 2 * tolerance + 1), dtype=bool)
    precision = (occ & binary_dilation(gt, k)).sum() / max(occ.sum(), 1)
    recall = (seen & binary_dilation(occ, k)).sum() / max(seen.sum(), 1)
    return precision, recall


# ---- a simulated scene for the matcher's tests -----------------------------------------------------------
MODEL = SensorModel(max_range=30.0, max_urange=29.0)
RES = 0.047  # walls of the simulated world (whole metres) do not fall on cell boundaries


def scan_at(pose, n=181):
    segs = world_segments()
    ang = np.linspace(-np.pi / 2, np.pi / 2, n)
    dirs = np.stack([np.cos(pose[2] + ang), np.sin(pose[2] + ang)], axis=1)
    r = raycast(segs, pose[0], pose[1], dirs, 30.0)
    r[~np.isfinite(r)] = 81.0
    return r, ang


def slot(beams):
    """One climb's patch slot with room for ``beams`` beams (0: no room, the climb reads the map)."""
    occ, mean, org = patch_workspace(1, beams)
    return Patches(occ[0], mean[0], org[0])


def grid0(g):
    """Map 0 of grid set g as the scan matcher's functions take it."""
    return g.view(0)


def climb(lstep, astep, iterations, coarse=1, fit=0, fit_from=2):
    return Climb(float(lstep), float(astep), int(iterations), int(coarse), int(fit), int(fit_from))


def map_of(poses, res=0.047):
    """One map of the scans seen from ``poses`` in the simulator's ring (the mapper has its own reference
    test, so the matcher's tests take its map as given)."""
    g = GridSet(1, res)
    for p in poses:
        r, a = scan_at(p)
        integrate_scan(g, [0], np.array([p]), np.zeros(3), r, a, MODEL)
    return g


def cells_with_hits(map_dir, log, trajectory, stamps=None):
    """The cells of ``map_dir``'s map (bool, as map.npy) in which some reading of ``log`` ends: each scan (of
    ``stamps`` only where given) at its pose in ``trajectory``, readings below the run's maxRange and
    maxUrange (metrics.json), each end point by plain trigonometry."""
    import json

    from rbpf.logs import open_log
    from rbpf.outputs import read_trajectory

    prob, origin, res = read_map(f"{map_dir}/map.yaml")
    ranges = json.loads(open(f"{map_dir}/metrics.json").read())["ranges"]
    pose_of = dict(zip(*read_trajectory(trajectory)))
    has = np.zeros(prob.shape, dtype=bool)
    i0, j0 = int(round(origin[0] / res)), int(round(origin[1] / res))
    for s in open_log(str(log)):
        if (stamps is not None and s.stamp_str not in stamps) or s.stamp_str not in pose_of:
            continue
        x, y, t = pose_of[s.stamp_str]
        mx, my, mt = s.laser_pose
        lx, ly = x + math.cos(t) * mx - math.sin(t) * my, y + math.sin(t) * mx + math.cos(t) * my
        r, a = np.asarray(s.ranges, float), np.asarray(s.angles, float)
        ok = np.isfinite(r) & (r > 0) & (r < ranges["maxRange"]) & (r <= ranges["maxUrange"])
        i = np.floor((lx + r[ok] * np.cos(t + mt + a[ok])) / res).astype(int) - i0
        j = np.floor((ly + r[ok] * np.sin(t + mt + a[ok])) / res).astype(int) - j0
        inside = (i >= 0) & (j >= 0) & (i < prob.shape[1]) & (j < prob.shape[0])
        has[j[inside], i[inside]] = True
    return has


def read_pgm(path):
    """A binary PGM image as rows (top row first)."""
    data = path.read_bytes()
    parts, pos = [], 0
    while len(parts) < 4:                       # magic, width, height, maxval; comments skipped
        while data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end:end + 1].isspace():
            end += 1
        parts.append(data[pos:end])
        pos = end
    w, h = int(parts[1]), int(parts[2])
    return np.frombuffer(data[pos + 1:pos + 1 + w * h], dtype=np.uint8).reshape(h, w)


# ---- odometry ----------------------------------------------------------------------------------------
def odometry_error(sim_dir):
    """The relation error of a simulated log's own odometry (``sim.clf`` against ``relations.txt``)."""
    from rbpf.accuracy import evaluate, read_relations
    from rbpf.logs import open_log

    stamps, odom = [], []
    for s in open_log(sim_dir / "sim.clf"):
        stamps.append(s.stamp_str)
        odom.append(s.odom)
    return evaluate(stamps, np.array(odom), read_relations(sim_dir / "relations.txt"))
