"""``rbpf localize``: Monte Carlo localization of a log's scans on a fixed map (a map_server map).

The filter of ``rbpf run`` with the map held fixed: the same odometry motion model, the same scan matching
on the likelihood field and the same improved proposal where the match is good (plain motion sampling with
its likelihood weight where it is not), resampling on Neff; no particle changes the map, so all of them
share its tiles and an update costs the matching alone. The particles start round ``initial_pose`` (the
first scan's pose in the map's frame). Every scan's pose is then the best particle's at the last update
composed with the odometry since, matched once more against the map (as ``rbpf run``'s refinement does).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from rbpf.config import Config
from rbpf.errors import InputError
from rbpf.finalmap import compose_trajectory, refine_trajectory
from rbpf.prediction import Gate, OdometryJumps
from rbpf.prepare import effective_config, measured_lag, motion_stream, progress_bar, resolve_log, sensor_model
from rbpf.report import lag_report
from rbpf.scanstore import ScanCache

SPREAD = (0.1, 0.1, 0.05)     # default spread of the initial particles round the given pose (m, m, rad)
# global localization (no initial pose): the first scan's PLACES best separated poses anywhere in the map,
# found by branch and bound on a likelihood grid of GLOBAL_RES cells (GLOBAL_SIGMA wide) with the scan's
# points within GLOBAL_REACH, --maxParticles particles spread over them; KLD sampling then shrinks the set
# as they come to agree
PLACES = 50
# KLD sampling (Fox 2003): after each resampling the particle count is the number that bounds, with
# probability 1 - KLD_DELTA, the KL divergence between the particles and the posterior by KLD_EPSILON, given
# the number k of histogram bins (KLD_BIN: x, y in metres, theta in radians) the particles occupy; between
# --minParticles and --maxParticles
KLD_EPSILON, KLD_Z = 0.05, 2.326          # z: the upper 1 - delta quantile of the normal, delta = 0.01
KLD_BIN = (0.5, 0.5, math.radians(10.0))
MIN_PARTICLES, MAX_PARTICLES = 30, 200    # 30: the filter's own count (rbpf run's proposal quality)
# an update costs the matching alone here (no map to write), so updates come twice as often as GMapping's
# default travel: every half metre or half radian, unless the configuration says otherwise
UPDATE = (0.5, 0.5)
GLOBAL_RES, GLOBAL_SIGMA, GLOBAL_REACH = 0.1, 0.15, 12.0
CONVERGED_M = 0.25            # converged: the particles' positions spread less than this (m): well under a room,
                              # well over the spread of particles tracking one pose
# the scans and the map disagree (another building, a wrong initial pose) where fewer than this share of the
# scans' end points, at the poses found, land on the map's walls (within a cell): a scan of the building the
# map shows, matched, puts most of them there; one of another building, wherever it is placed, few
ON_WALLS = 0.5
OUTSIDE = 0.9                 # warn where fewer of the poses found than this share lie on the map


def parse_pose(text: str, what: str) -> np.ndarray:
    """'x,y,theta' -> array; a usage error naming ``what`` otherwise."""
    from rbpf.errors import UsageError

    try:
        v = np.array([float(x) for x in str(text).split(",")], dtype=np.float64)
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise UsageError(f"{what} {text!r}: expected three numbers x,y,theta")
    return v


def kld_count(poses: np.ndarray, lo: int, hi: int) -> int:
    """Fox 2003's sample size for the bins ``poses`` occupy, clamped to [lo, hi]. The bins are centred on the
    particles' mean pose, so that a cluster tighter than a bin (the improved proposal's usual posterior)
    counts as one bin wherever it lies, not as two to four by where the bins' edges happen to cut it."""
    from rbpf.poses import wrap

    mean = np.r_[poses[:, :2].mean(axis=0), math.atan2(np.sin(poses[:, 2]).mean(), np.cos(poses[:, 2]).mean())]
    d = np.c_[poses[:, :2] - mean[:2], wrap(poses[:, 2] - mean[2])]
    size = np.asarray(KLD_BIN)
    b = np.floor(d / size + 0.5).astype(np.int64)
    k = np.unique(b, axis=0).shape[0]
    if k <= 1:
        return int(lo)
    a = 2.0 / (9.0 * (k - 1))
    n = (k - 1) / (2.0 * KLD_EPSILON) * (1.0 - a + math.sqrt(a) * KLD_Z) ** 3
    return int(min(max(math.ceil(n), lo), hi))


def spread_of(poses: np.ndarray, w: np.ndarray) -> float:
    """The weighted standard deviation of the particles' positions (m)."""
    mu = (w[:, None] * poses[:, :2]).sum(axis=0)
    d = poses[:, :2] - mu
    return float(np.sqrt((w * (d * d).sum(axis=1)).sum()))


class LocalizeJob:
    def __init__(self, log, map_yaml, out_dir, cfg: Config, initial_pose=None, spread=SPREAD,
                 global_search: bool = False, min_particles: int = MIN_PARTICLES,
                 max_particles: int = MAX_PARTICLES, skip_bad_lines=False, progress: bool | None = None,
                 visualizer=None, settle: int = 0):
        """``settle`` > 0: stop reading the log once the particles have stayed converged for that many
        updates (``rbpf run --continue`` finds a log's first pose so); the outputs then cover the scans read."""
        self.log = resolve_log(log)
        self.map_yaml = os.fspath(map_yaml)
        self.out_dir = out_dir
        self.cfg = cfg
        self.initial_pose = None if initial_pose is None else np.asarray(initial_pose, dtype=np.float64)
        self.spread = np.asarray(spread, dtype=np.float64)
        if self.spread.shape != (3,) or (self.spread < 0).any():
            raise InputError(f"initial spread {spread!r}: expected three numbers >= 0")
        self.skip_bad_lines = skip_bad_lines
        self.progress = progress
        self.global_search = bool(global_search)
        self.bounds = (int(min_particles), int(max_particles))
        if not 1 <= self.bounds[0] <= self.bounds[1]:
            raise InputError(f"--minParticles {min_particles} / --maxParticles {max_particles}: need "
                             f"1 <= min <= max")
        if self.global_search and self.initial_pose is not None:
            raise InputError("--global searches the whole map: give it or --initialPose, not both")
        if visualizer is None:
            from rbpf.viz import NullViz

            visualizer = NullViz()
        self.viz = visualizer
        self.settle = int(settle)
        self.notes = []
        self.places = 0
        self.converged_scan = None

    def run(self) -> dict:
        from rbpf.outputs import output_dir

        with output_dir(self.out_dir):
            try:
                return self._run()
            finally:
                self.viz.close()

    def _map(self):
        from rbpf.mapfile import grid_from_map, read_map_file

        prob, origin, res = read_map_file(self.map_yaml)
        try:
            grid = grid_from_map(prob, origin, res, self.cfg.fullnessThreshold)
        except InputError as e:
            raise InputError(f"{self.map_yaml}: {e}") from None
        return prob, origin, res, grid

    def _run(self) -> dict:
        from rbpf.filter import ParticleFilter
        from rbpf.outputs import write_json, write_text, write_trajectory

        t0 = time.perf_counter()
        prob, origin, res, grid = self._map()
        # the matcher works on the map's cells
        cfg = effective_config(self.cfg.replace(delta=res), self.log, self.skip_bad_lines, self.notes)
        cfg, lag = measured_lag(cfg, self.log, self.skip_bad_lines)
        self.cfg = cfg
        rng = np.random.default_rng(cfg.seed)
        lo, hi = self.bounds
        first = hi if self.global_search else min(max(cfg.particles, lo), hi)
        start_cfg = cfg.replace(particles=first)
        pf = ParticleFilter(start_cfg, sensor_model(cfg), rng, fixed_map=grid)
        reader = motion_stream(self.log, cfg, self.skip_bad_lines)
        gate, jumps = Gate(cfg), OdometryJumps(cfg.odomJump)
        bar = progress_bar("localize", self.log, cfg, self.progress)
        stamps, odom, cache = [], [], ScanCache()
        spreads, neffs, matched, scores, counts = [], [], [], [], []
        agreed = 0
        for k, scan in enumerate(reader):
            scan = jumps(scan, k)
            if gate(scan):
                if pf.last_odom is None:
                    self._place(pf, scan, rng, prob, origin, res)
                info = pf.update(scan, k)
                w = info["weights"]
                spreads.append(spread_of(pf.poses, w))
                if self.converged_scan is None and spreads[-1] < CONVERGED_M:
                    self.converged_scan = k
                if info["resampled"]:           # the weights are even: the count follows the particles' spread
                    n = kld_count(pf.poses, lo, hi)
                    if n != pf.n:
                        pf.resize(n, cfg.replace(particles=n))
                counts.append(pf.n)
                self.viz.update(pf, scan, k, info)
                neffs.append(info["neff"])
                matched.append(float(np.mean(info["matched"])))
                scores.append(float(np.mean(info["score"])))
                agreed = agreed + 1 if spreads[-1] < CONVERGED_M else 0
            stamps.append(scan.stamp_str)
            odom.append(scan.odom)
            cache.add(scan)
            bar.update(k + 1, updates=pf.updates)
            if self.settle and agreed >= self.settle:
                break
        bar.close()
        if pf.updates == 0:
            raise InputError(f"{self.log}: no scan to localize")
        t_filter = time.perf_counter() - t0
        odom = np.array(odom)
        upd_scans, upd_poses = pf.tree.path(pf.nodes[pf.best()])
        online = compose_trajectory(upd_scans, upd_poses, odom)
        write_trajectory(self.out_dir, stamps, online, name="trajectory.online")
        t1 = time.perf_counter()
        traj = refine_trajectory(grid, self.log if cache.full else cache.items, online, cfg, sensor_model(cfg),
                                 self.skip_bad_lines)
        write_trajectory(self.out_dir, stamps, traj)
        t_refine = time.perf_counter() - t1
        self.viz.finish(pf, len(stamps) - 1, float(stamps[-1]), prob, origin, res)
        write_text(os.path.join(self.out_dir, "config.toml"), cfg.to_toml())
        metrics = self._metrics(pf, stamps, spreads, neffs, matched, scores, lag, traj, prob, origin, res)
        metrics["particle_counts"] = {"first": counts[0], "last": counts[-1], "min": min(counts),
                                      "max": max(counts), "mean": float(np.mean(counts)),
                                      "bounds": list(self.bounds)}
        metrics["stages_s"] = {"filter": t_filter, "refine": t_refine, **{k: float(v) for k, v in pf.times.items()}}
        metrics["wall_s"] = time.perf_counter() - t0
        metrics["seconds_per_scan"] = metrics["wall_s"] / max(len(stamps), 1)
        write_json(os.path.join(self.out_dir, "metrics.json"), metrics)
        return metrics

    def _places(self, scan, prob, origin, res) -> np.ndarray:
        """The first scan's best separated poses anywhere in the map ``prob`` (global localization)."""
        from rbpf.loops import robot_points
        from rbpf.occupancy import OCCUPIED_THRESH
        from scanmatch.correlative import build_pyramid
        from scanmatch.globalsearch import best_places

        with np.errstate(invalid="ignore"):
            rows, cols = np.nonzero(prob > OCCUPIED_THRESH)
        walls = np.c_[origin[0] + (cols + 0.5) * res, origin[1] + (rows + 0.5) * res]
        span = max(prob.shape) * res / GLOBAL_RES
        pyr = build_pyramid(walls, GLOBAL_RES, GLOBAL_SIGMA, max(1, int(math.ceil(math.log2(max(span, 2.0))))))
        pts = robot_points(scan.ranges, scan.angles, np.asarray(scan.laser_pose, dtype=np.float64),
                           self.cfg.maxRange, self.cfg.maxUrange, reach=GLOBAL_REACH)
        if pts.shape[0] < 10:
            raise InputError(f"{self.log}: the first scan has {pts.shape[0]} points within {GLOBAL_REACH:g} m: "
                             f"too few to search the map with")
        poses, _ = best_places(pyr, pts, PLACES)
        if poses.shape[0] == 0:
            raise InputError(f"{self.log}: its first scan matches nowhere in the map {self.map_yaml}")
        return poses

    def _place(self, pf, scan, rng, prob, origin, res) -> None:
        """The particles round the initial pose (particle 0 on it), or for global localization round the first
        scan's best places (the first of each on it); the first scan's odometry as the last."""
        if self.global_search:
            starts = self._places(scan, prob, origin, res)
            self.places = int(starts.shape[0])
        else:
            start = self.initial_pose
            if start is None:
                start = np.asarray(scan.odom, dtype=np.float64)
                self.notes.append("no --initialPose: the first scan is placed at its odometry pose (the frame of "
                                  "an rbpf run of the same log)")
            starts = start[None, :]
        noise = rng.standard_normal((pf.n, 3)) * self.spread
        noise[:starts.shape[0]] = 0.0
        pf.poses = starts[np.arange(pf.n) % starts.shape[0]] + noise
        pf.last_odom = np.asarray(scan.odom, dtype=np.float64).copy()

    def _metrics(self, pf, stamps, spreads, neffs, matched, scores, lag, traj, prob, origin, res) -> dict:
        spreads = np.array(spreads)
        under = np.nonzero(spreads < CONVERGED_M)[0]
        # converged from the first update after which the spread stays under CONVERGED_M
        stays = None
        if under.size and spreads[-1] < CONVERGED_M:
            above = np.nonzero(spreads >= CONVERGED_M)[0]
            stays = int(above[-1] + 1) if above.size else 0
        first = None if self.converged_scan is None else {"scan": self.converged_scan,
                                                           "stamp": stamps[self.converged_scan]}
        from rbpf.compare import endpoint_agreement

        share = float(np.mean(matched))
        on_walls = endpoint_agreement(self.log, stamps, traj, prob, origin, res, self.cfg, self.skip_bad_lines)
        warning = None
        if on_walls < ON_WALLS:
            # particles that agree on a place that does not explain the scans have not converged
            stays = first = None
            warning = (f"did not converge: only {100 * on_walls:.0f} % of the scans' end points land on the map's "
                       f"walls: the log and the map {self.map_yaml} do not match (another building, or a wrong "
                       f"initial pose)")
        elif stays is None:
            warning = f"the particles did not converge (their spread ends at {spreads[-1]:.2f} m)"
        x0, y0 = origin
        inside = float(np.mean((traj[:, 0] >= x0) & (traj[:, 0] < x0 + prob.shape[1] * res)
                               & (traj[:, 1] >= y0) & (traj[:, 1] < y0 + prob.shape[0] * res)))
        if warning is None and inside < OUTSIDE:
            warning = (f"{100 * (1 - inside):.0f} % of the poses found lie outside the map {self.map_yaml}: "
                       f"the robot left the mapped area, or the initial pose is wrong")
        return {"log": self.log, "map": self.map_yaml, "scans": len(stamps), "updates": pf.updates,
                "resamplings": pf.resamplings, "particles": pf.n,
                "global": {"places": self.places, "first_converged": first} if self.global_search else None,
                "converged": {"update": stays, "threshold_m": CONVERGED_M,
                              "spread_m": {"first": float(spreads[0]), "last": float(spreads[-1]),
                                           "max": float(spreads.max())}},
                "matched_share": share, "endpoint_agreement": on_walls, "mean_match_score": float(np.mean(scores)),
                "neff": {"mean": float(np.mean(neffs)), "min": float(np.min(neffs))},
                "scans_inside_map": inside, "odometry_lag": lag_report(self.cfg, lag),
                "notes": self.notes,
                "warning": warning}
