"""Scan-to-map odometry for planar lasers with kiss-icp. The only module that imports kiss_icp (lazily).

Plain arrays in: each scan is given as its end points (M, 2) in the robot frame; the result is the robot's
pose (x, y, theta) in the odometry frame of the first scan. The points go to kiss-icp as N x 3 with z = 0;
each estimate is projected back onto the plane (z, roll and pitch dropped) so that the 6-DoF solver cannot
drift out of it. kiss-icp's own prediction is constant velocity; given a wheel-odometry increment, that is the
initial guess instead (kiss-icp converges only within about a voxel of the truth, so a good guess matters).
"""

from __future__ import annotations

import math

import numpy as np


def default_voxel(ranges: np.ndarray, angular_step: float) -> float:
    """Voxel size (m) for a planar laser: twice the spacing of neighbouring beams' end points at the median
    range, within 10 cm .. 50 cm. (kiss-icp's own default, 1 % of the maximum range, suits 3D sweeps of
    100 000 points; a 2D scan has a few hundred, and coarse voxels leave too few to register.)"""
    r = np.asarray(ranges, dtype=np.float64)
    r = r[np.isfinite(r) & (r > 0)]
    med = float(np.median(r)) if r.size else 5.0
    return float(min(0.5, max(0.1, 2.0 * med * abs(angular_step))))


def se2_to_matrix(x: float, y: float, t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    m = np.eye(4)
    m[0, 0], m[0, 1], m[1, 0], m[1, 1] = c, -s, s, c
    m[0, 3], m[1, 3] = x, y
    return m


def matrix_to_se2(m: np.ndarray) -> np.ndarray:
    return np.array([m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])])


def planar(m: np.ndarray) -> np.ndarray:
    """The nearest planar motion: translation in x, y and the rotation about z."""
    return se2_to_matrix(*matrix_to_se2(m))


class KissOdometry:
    """kiss-icp over a stream of planar scans.

    max_range    points farther than this are dropped (and the local map forgets beyond it)
    voxel_size   the map's voxel (m), see :func:`default_voxel`
    threads      threads for kiss-icp's registration (1 by default, so that it does not fight numba)
    fixed_threshold  the correspondence scale (m; pairs within 3x are matched); None = kiss-icp's adaptive
                 threshold, which on sparse planar scans grows to metres and lets ICP slide, so
                 :class:`rbpf.odometry.KissStream` passes 3 voxels
    gate         (metres, radians): with a wheel guess, a registration that moves the pose farther than this
                 from the guess is rejected and the guess kept (counted in ``rejected``)
    """

    def __init__(self, max_range: float, voxel_size: float, threads: int = 1,
                 min_range: float = 0.0, max_points_per_voxel: int = 20, initial_threshold: float = 2.0,
                 min_motion_th: float = 0.1, fixed_threshold: float | None = None, max_iterations: int = 500,
                 gate=(0.3, 0.15)):
        try:
            from kiss_icp.config import KISSConfig
            from kiss_icp.mapping import get_voxel_hash_map
            from kiss_icp.preprocess import get_preprocessor
            from kiss_icp.registration import get_registration
            from kiss_icp.threshold import get_threshold_estimator
            from kiss_icp.voxelization import voxel_down_sample
        except ImportError as e:  # pragma: no cover - kiss-icp is a dependency
            raise ImportError("kiss-icp odometry needs the 'kiss-icp' package: pip install kiss-icp") from e
        cfg = KISSConfig()
        cfg.data.max_range = float(max_range)
        cfg.data.min_range = float(min_range)
        cfg.data.deskew = False
        cfg.mapping.voxel_size = float(voxel_size)
        cfg.mapping.max_points_per_voxel = int(max_points_per_voxel)
        cfg.registration.max_num_threads = int(threads)
        cfg.registration.max_num_iterations = int(max_iterations)
        cfg.adaptive_threshold.initial_threshold = float(initial_threshold)
        cfg.adaptive_threshold.min_motion_th = float(min_motion_th)
        if fixed_threshold:
            cfg.adaptive_threshold.fixed_threshold = float(fixed_threshold)
        self.config = cfg
        self.voxel_size = cfg.mapping.voxel_size
        self._pre = get_preprocessor(cfg)
        self._reg = get_registration(cfg)
        self._map = get_voxel_hash_map(cfg)
        self._thr = get_threshold_estimator(cfg)
        self._down = voxel_down_sample
        self.pose = np.eye(4)
        self.delta = np.eye(4)
        self.frames = 0
        self._recent = []
        self.gate = (float(gate[0]), float(gate[1]))
        self.rejected = 0
        self.skipped = 0

    # without a wheel guess, ICP started from constant velocity fails when the robot starts or stops turning
    # (a 10-degree error moves far points by more than a voxel): also start from standing still and from
    # turns of +-TURNS rad, and keep the result that explains most points
    TURNS = (0.12, 0.25)
    min_reach_voxels = 10   # scans whose points (95 %) lie closer than this many voxels are not registered
    recent_scans = 5
    good_fit = 0.8     # a result whose points sit this well in the map (score per point) is kept as it is

    def _align(self, source, initial, sigma, search):
        reg = self._reg.align_points_to_map
        best = planar(reg(source, self._map, initial, 3.0 * sigma, sigma))
        if not search:
            return best
        from scipy.spatial import cKDTree

        # fitness against the last few scans' points (the local map can hold 10^5 points: a tree of it per scan
        # costs more than the registration)
        tree = cKDTree(np.concatenate(self._recent))
        score = self._inliers(tree, source, best, sigma)
        if score >= self.good_fit * source.shape[0]:
            return best
        starts = [self.pose]
        for t in self.TURNS:
            for sgn in (1.0, -1.0):
                starts.append(initial @ se2_to_matrix(0.0, 0.0, sgn * t))
        for start in starts:
            cand = planar(reg(source, self._map, start, 3.0 * sigma, sigma))
            sc = self._inliers(tree, source, cand, sigma)
            if sc > score + 1e-9:
                best, score = cand, sc
        return best

    @staticmethod
    def _inliers(tree, source, pose, sigma):
        pts = source[:, :2] @ pose[:2, :2].T + pose[:2, 3]
        d, _ = tree.query(pts, distance_upper_bound=3.0 * sigma)
        ok = np.isfinite(d)
        return float(np.sum(1.0 - (d[ok] / (3.0 * sigma)) ** 2))

    def register(self, points_xy: np.ndarray, guess=None) -> np.ndarray:
        """Add one scan; returns the robot pose (x, y, theta). ``guess``: the robot's motion since the
        previous scan (dx, dy, dtheta in the previous robot frame), e.g. from wheel odometry; None = constant
        velocity."""
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        frame = np.zeros((pts.shape[0], 3))
        frame[:, :2] = pts
        frame = self._pre.preprocess(frame, np.zeros(0), np.eye(4))
        down = self._down(frame, self.voxel_size * 0.5)
        source = self._down(down, self.voxel_size * 1.5)
        step = se2_to_matrix(*guess) if guess is not None else self.delta
        initial = self.pose @ step
        reach = float(np.percentile(np.hypot(pts[:, 0], pts[:, 1]), 95)) if pts.shape[0] else 0.0
        if reach < self.min_reach_voxels * self.voxel_size:
            # everything within a few voxels (an obstacle against the laser): nothing to register on; keep the
            # prediction and leave the map alone
            self.skipped += 1
            self.pose = initial
            self.frames += 1
            return matrix_to_se2(initial)
        if self.frames == 0 or self._map.empty() or source.shape[0] < 3:
            new = initial
        else:
            sigma = self._thr.get_threshold()
            new = self._align(source, initial, sigma, guess is None)
            if guess is not None:
                # a registration far from the wheel guess is a wrong minimum more often than a wheel error
                dev = matrix_to_se2(np.linalg.inv(initial) @ new)
                if abs(dev[2]) > self.gate[1] or math.hypot(dev[0], dev[1]) > self.gate[0]:
                    new = initial
                    self.rejected += 1
            self._thr.update_model_deviation(np.linalg.inv(initial) @ new)
        if down.shape[0]:
            self._map.update(down, new)
            self._recent.append(down[:, :2] @ new[:2, :2].T + new[:2, 3])
            del self._recent[:-self.recent_scans]
        self.delta = planar(np.linalg.inv(self.pose) @ new)
        self.pose = new
        self.frames += 1
        return matrix_to_se2(new)
