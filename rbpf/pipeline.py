"""Runs as lists of steps: read the log, estimate, write the outputs."""

from __future__ import annotations

import os
import time

import numpy as np

from rbpf.config import Config
from rbpf.errors import InputError
from rbpf.logs import open_log, range_limits


def sample_log_path() -> str:
    """The bundled sample log (made by ``rbpf simulate``)."""
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.join(here, "data", "sample.clf.gz")


def resolve_log(log) -> str:
    return os.fspath(log) if log else sample_log_path()


def effective_config(cfg: Config, log: str, skip_bad_lines: bool = False) -> Config:
    """Fill maxRange / maxUrange from the log where the config leaves them unset."""
    if cfg.maxRange is not None and cfg.maxUrange is not None:
        return cfg
    mr, mu = range_limits(log, skip_bad_lines=skip_bad_lines)
    max_range = cfg.maxRange if cfg.maxRange is not None else mr
    max_urange = cfg.maxUrange if cfg.maxUrange is not None else min(mu, max_range)
    return cfg.replace(maxRange=float(max_range), maxUrange=float(max_urange))


def sensor_model(cfg: Config):
    from rbpf.mapper import SensorModel

    return SensorModel(cfg.lOcc, cfg.lFree, cfg.lPrior, cfg.lMin, cfg.lMax, cfg.maxRange, cfg.maxUrange)


class MapJob:
    """``rbpf map``: the known-pose mapper along raw odometry or a trajectory file."""

    def __init__(self, log, out_dir, cfg: Config, poses: str = "odometry", skip_bad_lines=False,
                 progress: bool | None = None):
        self.log = resolve_log(log)
        self.out_dir = out_dir
        self.poses = poses
        self.skip_bad_lines = skip_bad_lines
        self.progress = progress
        self.cfg = cfg

    def run(self) -> dict:
        from rbpf.outputs import ensure_dir

        ensure_dir(self.out_dir)
        t0 = time.perf_counter()
        self.cfg = effective_config(self.cfg, self.log, self.skip_bad_lines)
        grids, stats, n = self._integrate()
        return self._write(grids, stats, n, time.perf_counter() - t0)

    def _trajectory(self):
        if self.poses == "odometry":
            return None
        from rbpf.outputs import read_trajectory

        stamps, poses = read_trajectory(self.poses)
        return dict(zip(stamps, poses))

    def _integrate(self):
        from rbpf.grid import GridSet
        from rbpf.mapper import integrate_scan
        from rbpf.progress import Progress

        traj = self._trajectory()
        model = sensor_model(self.cfg)
        grids = GridSet(1, self.cfg.delta, self.cfg.tileShift)
        reader = open_log(self.log, skip_bad_lines=self.skip_bad_lines)
        bar = Progress("map", self.progress)
        which = np.zeros(1, dtype=np.int64)
        n = 0
        for k, s in enumerate(reader):
            pose = s.odom if traj is None else traj.get(s.stamp_str)
            if pose is None:
                continue
            integrate_scan(grids, which, pose[None], s.laser_pose, s.ranges, s.angles, model)
            n += 1
            bar.update(k + 1)
        bar.close()
        if traj is not None and n == 0:
            raise InputError(f"{self.poses}: no timestamp matches a scan of {self.log}")
        return grids, reader.stats, n

    def _write(self, grids, stats, n, wall):
        from rbpf.maps import dense_map, map_quality
        from rbpf.outputs import write_json, write_map, write_text

        prob, origin = dense_map(grids, 0, self.cfg.mapModel)
        info = write_map(self.out_dir, prob, origin, self.cfg.delta)
        write_text(os.path.join(self.out_dir, "config.toml"), self.cfg.to_toml())
        metrics = {"log": self.log, "poses": self.poses, "scans_integrated": n, "read": stats.as_dict(),
                   "map": info, "map_quality": map_quality(prob), "wall_s": wall,
                   "tiles": grids.tiles_in_use, "map_bytes": grids.nbytes_in_use()}
        write_json(os.path.join(self.out_dir, "metrics.json"), metrics)
        return metrics
