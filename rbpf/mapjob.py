"""``rbpf map``: the known-pose mapper along raw odometry or a trajectory file."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from rbpf.config import Config
from rbpf.errors import InputError
from rbpf.logs import open_log
from rbpf.odometry import odometry_stream
from rbpf.prepare import effective_config, progress_bar, resolve_log, sensor_model


class MapJob:
    """``rbpf map``: the known-pose mapper along raw odometry or a trajectory file."""

    def __init__(self, log, out_dir, cfg: Config, poses: str = "odometry", skip_bad_lines=False,
                 progress: bool | None = None, model: str = "inverse"):
        self.log = resolve_log(log)
        self.out_dir = out_dir
        self.poses = poses
        self.skip_bad_lines = skip_bad_lines
        self.progress = progress
        # the map drawn: 'inverse' (log-odds) or 'forward' (rbpf.forward), whatever the run's mapModel says
        self.cfg = dataclasses.replace(cfg, mapModel=model)

    def run(self) -> dict:
        from rbpf.outputs import output_dir

        with output_dir(self.out_dir):
            t0 = time.perf_counter()
            self.range_notes = []
            self.cfg = effective_config(self.cfg, self.log, self.skip_bad_lines, self.range_notes)
            grids, stats, n = self._integrate()
            built = self._forward(grids)
            return self._write(grids, built, stats, n, time.perf_counter() - t0)

    def _forward(self, grids):
        """The forward model's MAP map of the integrated scans, started from the inverse map; None for the
        inverse model."""
        if self.kept is None:
            return None
        from rbpf.forwardmap import build

        _, scans, poses = zip(*self.kept) if self.kept else ((), (), ())
        return build(grids, scans, poses, self.cfg)

    def _trajectory(self):
        if self.poses == "odometry":
            return None
        from rbpf.outputs import read_trajectory

        stamps, poses = read_trajectory(self.poses)
        return dict(zip(stamps, poses))

    def _integrate(self):
        from rbpf.grid import GridSet
        from rbpf.mapper import integrate_scan

        traj = self._trajectory()
        if traj is None and self.cfg.odometry == "none":
            raise InputError(f"{self.log}: odometry = 'none' gives no poses to map with: `rbpf run --odometry none` "
                             "estimates them, and `rbpf map --poses` its trajectory.txt maps them")
        model = sensor_model(self.cfg)
        grids = GridSet(1, self.cfg.delta, self.cfg.tileShift, prior=self.cfg.lPrior)
        reader = odometry_stream(open_log(self.log, skip_bad_lines=self.skip_bad_lines,
                                          **self.cfg.source_options()), self.cfg)
        bar = progress_bar("map", self.log, self.cfg, self.progress)
        which = np.zeros(1, dtype=np.int64)
        n = 0
        self.stamps, self.odom = [], []
        self.kept = [] if self.cfg.mapModel == "forward" else None     # (stamp, scan, pose): the forward map's input
        for k, s in enumerate(reader):
            pose = s.odom if traj is None else traj.get(s.stamp_str)
            if pose is None:
                continue
            if traj is None:
                self.stamps.append(s.stamp_str)
                self.odom.append(s.odom)
            integrate_scan(grids, which, pose[None], s.laser_pose, s.ranges, s.angles, model)
            if self.kept is not None:
                self.kept.append((s.stamp_str, s, pose))
            n += 1
            bar.update(k + 1)
        bar.close()
        if traj is not None and n == 0:
            raise InputError(f"{self.poses}: no timestamp matches a scan of {self.log}")
        return grids, reader.stats, n

    def _write(self, grids, built, stats, n, wall):
        from rbpf.maps import dense_map, map_quality
        from rbpf.outputs import write_json, write_map, write_text, write_trajectory

        forward = None
        if built is not None:
            from rbpf.forwardmap import write_residuals

            prob, origin = built.prob, built.origin
            forward = {**built.info, **write_residuals(self.out_dir, built, [k[0] for k in self.kept], self.cfg.delta)}
        else:
            prob, origin = dense_map(grids, 0)
        info = write_map(self.out_dir, prob, origin, self.cfg.delta)
        if self.stamps:                 # raw odometry: its trajectory too, for rbpf eval and rbpf compare
            write_trajectory(self.out_dir, self.stamps, np.array(self.odom))
        write_text(os.path.join(self.out_dir, "config.toml"), self.cfg.to_toml())
        metrics = {"log": self.log, "poses": self.poses, "scans_integrated": n, "read": stats.as_dict(),
                   "map": info, "map_quality": map_quality(prob), "wall_s": wall,
                   "tiles": grids.tiles_in_use, "map_bytes": grids.nbytes_in_use(), "forward_model": forward,
                   "ranges": {"maxRange": self.cfg.maxRange, "maxUrange": self.cfg.maxUrange,
                              "why": "; ".join(self.range_notes) or "set by the configuration"}}
        write_json(os.path.join(self.out_dir, "metrics.json"), metrics)
        return metrics
