"""The motion input of each filter update: the odometry with its jumps cut out, the update gating, and without
odometry the particles' own constant-velocity prediction."""

from __future__ import annotations

import numpy as np

from rbpf.config import Config
from rbpf.poses import compose, inverse, relative_many, wrap


class ConstantVelocity:
    """The motion input without odometry (``odometry = "none"``): each particle moves at its own recent
    velocity, its motion over its last ``cvSmooth`` updates (the turn over its last ``cvSmoothTurn``) per
    second, for the time since the last scan (at most MAX_GAP s). The clock is the scans' timestamps, unless
    they bunch (more than UNRELIABLE of the intervals so far under BUNCHED x the mean scan period: a logger
    that buffers scans and stamps them as it writes them); then it is the scan count, one mean
    period a scan, since the laser scans at its rate whatever the stamps say. Every scan is an update, so each particle's
    matching on its own map corrects its prediction scan by scan, and the particles are the hypotheses of where
    the scans slipped (along a corridor, where the matching cannot tell). The scan's odometry pose is the last
    one moved by the best particle's prediction (the run's ``odom`` bookkeeping). The prediction depends only
    on the filter's state and the scans' times, so a resumed run predicts as the interrupted one did."""

    MAX_GAP = 1.0
    BUNCHED = 0.2       # an interval under this share of the mean scan period is bunched ...
    UNRELIABLE = 0.05   # ... and with more than this share of them, the stamps are not a clock
    MIN_SCANS = 20      # the stamps are trusted until this many scans have been seen

    def __init__(self, cfg: Config):
        self.smooth = int(cfg.cvSmooth)
        self.smooth_turn = int(cfg.cvSmoothTurn)
        self.stamps = np.empty(1024)   # every scan's time, in read order (the path nodes' scan indices index it)
        self.count = 0
        self.bunched = 0

    def _add(self, stamp: float) -> None:
        if self.count == self.stamps.shape[0]:
            self.stamps = np.concatenate([self.stamps, np.empty_like(self.stamps)])
        if self.count >= 2:
            period = (stamp - self.stamps[0]) / self.count
            self.bunched += int(stamp - self.stamps[self.count - 1] < self.BUNCHED * period)
        self.stamps[self.count] = stamp
        self.count += 1

    def _clock(self, index):
        """The time of the scans ``index`` on the run's clock (seconds): their stamps, or where the stamps
        bunch, their count times the mean scan period."""
        n = self.count
        if n > self.MIN_SCANS and self.bunched > self.UNRELIABLE * (n - 1):
            period = (self.stamps[n - 1] - self.stamps[0]) / (n - 1)
            return np.asarray(index, dtype=np.float64) * period
        return self.stamps[index]

    def steps(self, pf) -> np.ndarray:
        """(N, 3) each particle's predicted (forward, left, turn) since its last update."""
        now = self._clock(self.count - 1)
        step = np.zeros((pf.n, 3))
        for m, axes in ((self.smooth, slice(0, 2)), (self.smooth_turn, slice(2, 3))):
            s0, p0, s1, p1 = pf.recent_paths(m)
            span = self._clock(s1) - self._clock(s0)
            dt = np.clip(now - self._clock(s1), 0.0, self.MAX_GAP)
            scale = np.where((s1 > s0) & (span > 1e-6), dt / np.maximum(span, 1e-6), 0.0)
            step[:, axes] = (relative_many(p0, p1) * scale[:, None])[:, axes]
        return step

    def __call__(self, scan, pf, live: bool = True):
        """(the scan with its predicted odometry pose, each particle's increment in the motion model's form or
        None)."""
        import dataclasses

        self._add(float(scan.stamp))
        if not live:
            return scan, None
        if pf.last_odom is None:
            return dataclasses.replace(scan, odom=np.zeros(3)), None
        step = self.steps(pf)
        odom = compose(pf.last_odom, step[pf.best()])
        return dataclasses.replace(scan, odom=odom), step


class OdometryJumps:
    """Cuts odometry jumps out of the stream: a step longer than ``odomJump`` metres between consecutive scans
    is taken as a glitch, not motion. The odometry after it is re-based so that it continues from the pose
    before the jump, the filter re-localises by scan matching, and the jump is reported."""

    def __init__(self, limit: float):
        self.limit = float(limit)
        self.prev_raw = None
        self.fix = np.zeros(3)          # corrected = fix (+) raw
        self.jumps = []

    def __call__(self, scan, k):
        import dataclasses

        raw = np.asarray(scan.odom, dtype=np.float64)
        if self.limit > 0 and self.prev_raw is not None:
            step = float(np.hypot(*(raw[:2] - self.prev_raw[:2])))
            if step > self.limit:
                before = compose(self.fix, self.prev_raw)
                self.fix = compose(before, inverse(raw))
                self.jumps.append({"scan": k, "stamp": scan.stamp_str, "line": scan.line, "metres": step})
        self.prev_raw = raw
        if not self.fix.any():
            return scan
        return dataclasses.replace(scan, odom=compose(self.fix, raw))


class Gate:
    """GMapping's update gating: integrate a scan when the odometry has travelled linearUpdate metres or
    turned angularUpdate radians since the last update, or temporalUpdate seconds passed (when > 0)."""

    def __init__(self, cfg: Config):
        self.lin, self.ang, self.per = cfg.linearUpdate, cfg.angularUpdate, cfg.temporalUpdate
        self.prev = None
        self.dist = 0.0
        self.turn = 0.0
        self.t_last = None

    def __call__(self, scan) -> bool:

        if self.prev is None:
            self.prev = scan.odom
            self.t_last = scan.stamp
            return True
        d = scan.odom - self.prev
        self.dist += float(np.hypot(d[0], d[1]))
        self.turn += abs(wrap(float(d[2])))
        self.prev = scan.odom
        if (self.dist >= self.lin or self.turn >= self.ang
                or (self.per > 0 and scan.stamp - self.t_last > self.per)):
            self.dist = self.turn = 0.0
            self.t_last = scan.stamp
            return True
        return False
