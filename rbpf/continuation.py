"""``rbpf run LOG --continue DIR``: mapping that goes on from what an earlier run wrote to DIR.

The earlier run's outputs hold its best estimate: the corrected trajectory of every scan of its log
(``trajectory.txt``), the log itself (named in ``metrics.json``) and its configuration (``config.toml``).
From them the earlier scans are integrated once more at their corrected poses into the map every particle
of the new run starts from (one map, its tiles shared copy-on-write, so a particle copies only the tiles
its own scans change). The new log's first pose is given (``--initialPose``) or found by global
localization on the earlier map (:class:`rbpf.localize.LocalizeJob`, stopped once its particles have
agreed for a while). After the filter the two logs are one sequence of scans: the earlier scans with their
corrected poses (their updates re-chosen along that trajectory by the filter's own travel gate), then the
new ones; the loop closure, the final map and the refinement run over all of it, so the outputs cover both
logs' scans and the new log's loops close against the old map too.
"""

from __future__ import annotations

import json
import os
import tempfile
from types import SimpleNamespace

import numpy as np

from rbpf.config import Config
from rbpf.errors import InputError
from rbpf.logs import open_log
from rbpf.prediction import Gate
from rbpf.scanstore import ScanCache, scan_source

SETTLE = 20      # global localization stops once its particles have agreed for this many updates


class Chain:
    """Two scan sources end to end (each a log path or kept scans), read in order, each with its own
    reading options."""

    def __init__(self, parts):
        self.parts = parts               # [(scans, cfg, skip_bad_lines)]

    def __iter__(self):
        for scans, cfg, skip in self.parts:
            yield from scan_source(scans, cfg, skip)


class Previous:
    """What a run wrote to ``folder`` that a run continuing it needs: its log, configuration, every scan's
    stamp and corrected pose, and those scans' beams (kept, or the log to read them from again)."""

    def __init__(self, folder: str, skip_bad_lines: bool = False):
        self.folder = os.fspath(folder)
        if not os.path.isdir(self.folder):
            raise InputError(f"{self.folder}: no such folder to continue from (the --out of an earlier rbpf run)")
        for name in ("trajectory.txt", "metrics.json", "config.toml", "map.yaml"):
            if not os.path.exists(os.path.join(self.folder, name)):
                raise InputError(f"{os.path.join(self.folder, name)}: missing; --continue needs the folder an "
                                 f"rbpf run wrote (its trajectory, metrics, configuration and map)")
        from rbpf.outputs import read_trajectory

        self.cfg = Config.load(os.path.join(self.folder, "config.toml"))
        path = os.path.join(self.folder, "metrics.json")
        try:
            with open(path) as f:
                m = json.load(f)
            # a run that continued another names every log its trajectory covers, in order
            self.logs = [str(x) for x in m.get("logs") or [m["log"]]]
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            raise InputError(f"{path}: no 'log' field naming the log of the earlier run") from None
        for log in self.logs:
            if not os.path.exists(log):
                raise InputError(f"{path}: its log {log} is not there any more; --continue integrates that "
                                 f"log's scans again at their corrected poses")
        self.map_yaml = os.path.join(self.folder, "map.yaml")
        self.stamps, self.poses = read_trajectory(os.path.join(self.folder, "trajectory.txt"))
        self.skip_bad_lines = skip_bad_lines
        self.scans = self._read_scans()
        self.updates = self._updates()

    def _read_scans(self):
        """The earlier logs' scans, checked against the trajectory stamp by stamp."""
        cache = ScanCache()
        n = 0
        where = os.path.join(self.folder, "trajectory.txt")
        for log in self.logs:
            for scan in open_log(log, skip_bad_lines=self.skip_bad_lines, **self.cfg.source_options()):
                if n >= len(self.stamps) or scan.stamp_str != self.stamps[n]:
                    at = f"scan {n} ({scan.stamp_str})" if n < len(self.stamps) else f"past its {n} poses"
                    raise InputError(f"{where}: does not match the scans of {log} at {at}")
                cache.add(scan)
                n += 1
        if n != len(self.stamps):
            raise InputError(f"{where}: {len(self.stamps)} poses, its logs {n} scans")
        if cache.full:
            return Chain([(log, self.cfg, self.skip_bad_lines) for log in self.logs])
        return cache.items

    def _updates(self) -> np.ndarray:
        """The scans the final map integrates: the filter's gate (linearUpdate / angularUpdate of travel)
        replayed along the corrected trajectory."""
        gate = Gate(self.cfg.replace(temporalUpdate=0.0))
        keep = [k for k, p in enumerate(self.poses) if gate(SimpleNamespace(odom=p, stamp=0.0))]
        return np.asarray(keep, dtype=np.int64)

    def source(self):
        return (self.scans, self.cfg, self.skip_bad_lines)

    def start_map(self, cfg):
        """The map every particle starts from: the earlier updates' scans at their corrected poses, in the
        particles' own form (no log-odds)."""
        from rbpf.finalmap import map_along
        from rbpf.scanstore import subset

        scans = subset(self.scans, self.updates, self.cfg, self.skip_bad_lines)
        return map_along(scans, cfg, self.poses[self.updates], log_odds=False)

    def first_pose(self, log, cfg, skip_bad_lines):
        """The new log's first pose on the earlier map, by global localization; (pose, what was found)."""
        from rbpf.localize import LocalizeJob

        with tempfile.TemporaryDirectory(prefix="rbpf-start-") as tmp:
            job = LocalizeJob(log, self.map_yaml, os.path.join(tmp, "out"), cfg, global_search=True,
                              skip_bad_lines=skip_bad_lines, progress=False, settle=SETTLE)
            m = job.run()
            from rbpf.outputs import read_trajectory

            _, traj = read_trajectory(os.path.join(tmp, "out", "trajectory.txt"))
        if m["warning"] or m["converged"]["update"] is None:
            raise InputError(f"{log}: global localization on the earlier map {self.map_yaml} found no start "
                             f"({m['warning'] or 'the particles did not agree'}); give the first pose with "
                             f"--initialPose x,y,theta")
        found = {"how": "global localization on the earlier map", "scans_read": m["scans"],
                 "converged_update": m["converged"]["update"], "endpoint_agreement": m["endpoint_agreement"]}
        return traj[0].copy(), found

    def join(self, st: dict, upd_scans: np.ndarray, upd_poses: np.ndarray, cfg, skip_bad_lines):
        """The run's state (stamps, odometry, scans) and best path with the earlier log's in front: the
        earlier scans' 'odometry' is their corrected trajectory, so that the scans between updates keep
        the motion that trajectory gives them."""
        n = len(self.stamps)
        out = dict(st)
        out["stamps"] = list(self.stamps) + list(st["stamps"])
        out["odom"] = np.vstack([self.poses, np.asarray(st["odom"], dtype=np.float64).reshape(-1, 3)])
        out["scans"] = Chain([self.source(), (st["scans"], cfg, skip_bad_lines)])
        scans = np.concatenate([self.updates, np.asarray(upd_scans, dtype=np.int64) + n])
        poses = np.vstack([self.poses[self.updates], upd_poses])
        return out, scans, poses
