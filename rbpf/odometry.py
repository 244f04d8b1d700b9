"""The filter's motion input: the log's wheel odometry, kiss-icp's scan-to-map odometry, or kiss-icp seeded by
the wheel odometry (``odometry = "wheel" | "kiss-icp" | "fused"``).

:func:`odometry_stream` wraps a log reader and replaces each scan's ``odom`` by the chosen source, so the
filter, ``rbpf map`` and ``rbpf odometry`` consume it the same way. kiss-icp poses are expressed in the wheel
odometry's frame at the first scan (its first pose is the first scan's wheel pose), so the trajectories of
all three can be compared directly.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from rbpf.poses import compose, relative

# motion-model noise when the motion input is kiss-icp alone (used when srr/srt/str/stt are all left at
# GMapping's wheel-odometry defaults): scan-to-map registration drifts less than wheels where it converges, so
# the proposal is narrower. Not for "fused", which keeps the wheel noise (see rbpf.prepare.effective_config)
NOISE_KEYS = ("srr", "srt", "str", "stt")
KISS_MOTION_NOISE = {"srr": 0.05, "srt": 0.1, "str": 0.05, "stt": 0.1}


def wheel_motion_noise() -> dict:
    """GMapping's defaults, as Config has them."""
    from rbpf.config import Config

    return {k: Config.__dataclass_fields__[k].default for k in NOISE_KEYS}


def scan_points(scan, max_range: float, max_urange: float) -> np.ndarray:
    """(M, 2) end points of the scan's real returns in the robot frame (no max-range or invalid readings)."""
    r = scan.ranges.astype(np.float64)
    ok = np.isfinite(r) & (r > 0) & (r < max_range) & (r <= max_urange)
    a = scan.angles[ok] + scan.laser_pose[2]
    rr = r[ok]
    x = scan.laser_pose[0] + rr * np.cos(a)
    y = scan.laser_pose[1] + rr * np.sin(a)
    return np.stack([x, y], axis=1)


def odometry_stream(reader, cfg):
    """The scans of ``reader`` with ``odom`` from ``cfg.odometry``; the reader itself when that is "wheel" or
    "none" (the filter predicts each scan's motion itself: :class:`rbpf.prediction.ConstantVelocity`)."""
    if cfg.odometry in ("wheel", "none"):
        return reader
    return KissStream(reader, cfg)


class KissStream:
    """Scans with kiss-icp odometry ("kiss-icp": constant-velocity guess; "fused": wheel increments as guess)."""

    def __init__(self, reader, cfg):
        self.reader = reader
        self.cfg = cfg
        self.stats = getattr(reader, "stats", None)
        self.seconds = 0.0

    def __getattr__(self, name):            # notes, params, ... of the wrapped reader
        return getattr(self.reader, name)

    def __iter__(self):
        import time

        from scanmatch.kiss import KissOdometry, default_voxel

        cfg = self.cfg
        kiss = None
        first = prev = None
        for scan in self.reader:
            t0 = time.perf_counter()
            if kiss is None:
                step = float(scan.angles[1] - scan.angles[0]) if scan.n_beams > 1 else 0.01
                voxel = cfg.kissVoxel or default_voxel(scan.ranges[scan.ranges < cfg.maxRange], step)
                kiss = KissOdometry(max_range=cfg.maxUrange, voxel_size=voxel, threads=cfg.kissThreads,
                                    fixed_threshold=3.0 * voxel)
            wheel = np.asarray(scan.odom, dtype=np.float64)
            guess = None
            if cfg.odometry == "fused" and prev is not None:
                guess = relative(prev, wheel)
            pose = kiss.register(scan_points(scan, cfg.maxRange, cfg.maxUrange), guess)
            if first is None:
                first = wheel
            prev = wheel
            out = compose(first, pose)
            self.seconds += time.perf_counter() - t0
            yield dataclasses.replace(scan, odom=out)
