"""The odometry's time offset against the laser, measured from the log, and the stream that corrects it.

A log pairs each scan with an odometry pose, but the two clocks need not agree: a driver's latency, a
logger that stamps on receipt, or a conversion that reconstructed the timestamps can shift one stream
against the other by a fraction of a second. On a straight run that does no harm; in a turn the odometry
then says the robot has turned by more (or less) than the scan shows, and the proposal starts the scan match
off by the turn rate times the offset (tenths of a radian), where the climb can settle on a wrong alignment.

The offset is measured on the log itself: pairs of nearby scans across a turn are matched with each other
(:func:`scanmatch.correlative.match`, exact on its grid), and the offset is the shift of the odometry's time
axis that makes the odometry's rotation between the two scans agree best with the scans' own (a robust mean
of the differences, on a grid of ``STEP`` seconds within ``MAX_LAG``). Only the rotation is used: it is what
the scans measure best, and what a time offset spoils most. The offset is applied only where it explains the
scans clearly better than none (``MIN_GAIN``), from at least ``MIN_PAIRS`` pairs, and only when it is at least
one scan period: a logger pairs each scan with an odometry pose to within a period, and correcting offsets
below it did not help the filter where it was measured, while larger ones did (docs/design.md, "The
odometry's clock").
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np

from rbpf.poses import relative

MAX_LAG = 1.0        # s searched either side of zero
STEP = 0.01          # s
TURN = 0.10          # rad of odometry rotation a pair of scans spans at least ...
MAX_GAP = 1.0        # s ... within this time
MAX_PAIRS = 300      # pairs matched at most
HEAD_SCANS = 8000    # scans read at most for the estimate
MIN_PAIRS = 30       # fewer matched pairs: no estimate (offset 0)
MIN_MATCH = 0.5      # a pair counts when its match scores this (mean likelihood of the points)
SCALE = 0.02         # rad: the robust cost's scale (a good match is within a few mrad)
MIN_GAIN = 0.75      # applied when the cost at the offset is at most this fraction of that at 0


@dataclasses.dataclass
class LagEstimate:
    seconds: float       # the scan at time t takes the odometry at t + seconds (negative: the odometry leads)
    pairs: int
    residual_at_zero: float   # rad, the median rotation difference with no offset
    residual: float           # rad, the same at the chosen offset
    why: str

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _monotone(stamps):
    t = np.asarray(stamps, dtype=np.float64)
    return np.maximum.accumulate(t) if t.size else t


def _differences(t, theta, pairs, rot, shift):
    a, b = t[pairs[:, 0]], t[pairs[:, 1]]
    return rot - (np.interp(b + shift, t, theta) - np.interp(a + shift, t, theta))


def costs(t, theta, pairs, rot, lags):
    """The robust cost of the differences between the scans' rotation and the odometry's over the pairs, for
    each lag (s): mean log(1 + (e / SCALE)^2), which a wrong match cannot dominate."""
    return np.array([float(np.mean(np.log1p((_differences(t, theta, pairs, rot, lag) / SCALE) ** 2)))
                     for lag in lags])


def estimate(scans, max_range: float, max_urange: float) -> LagEstimate:
    """The odometry's offset from an iterable of scans (the log's first ``HEAD_SCANS`` are read at most)."""
    from rbpf.loops import robot_points
    from scanmatch import correlative as cm

    stamps, odom = [], []
    pairs, rot = [], []
    anchor = None          # (index, scan) the next pair starts from
    for k, s in enumerate(scans):
        if k >= HEAD_SCANS or len(pairs) >= MAX_PAIRS:
            break
        stamps.append(float(s.stamp))
        odom.append(np.asarray(s.odom, dtype=np.float64))
        if anchor is None or float(s.stamp) - float(anchor[1].stamp) > MAX_GAP or s.stamp < anchor[1].stamp:
            anchor = (k, s)
            continue
        i, sa = anchor
        z = relative(odom[i], odom[k])
        if abs(z[2]) < TURN:
            continue
        anchor = (k, s)
        pa = robot_points(sa.ranges, sa.angles, sa.laser_pose, max_range, max_urange)
        pb = robot_points(s.ranges, s.angles, s.laser_pose, max_range, max_urange)
        if pa.shape[0] < 20 or pb.shape[0] < 20:
            continue
        pyr = cm.build_pyramid(pa, 0.05, 0.10, 6)
        x, y, th, score = cm.match(pyr, pb, z, 0.5, 0.5, MIN_MATCH)
        if score >= MIN_MATCH:
            pairs.append((i, k))
            rot.append(th)
    return decide(_monotone(stamps), np.unwrap([o[2] for o in odom]) if odom else np.zeros(0),
                  np.array(pairs, dtype=np.int64).reshape(-1, 2), np.array(rot))


def decide(t, theta, pairs, rot) -> LagEstimate:
    """The offset from matched pairs: scan indices ``pairs`` (P, 2) into the monotone stamps ``t`` and the
    unwrapped odometry headings ``theta``, ``rot`` the scans' own rotation between each pair's two scans."""
    n = int(pairs.shape[0])
    if n < MIN_PAIRS:
        return LagEstimate(0.0, n, math.nan, math.nan,
                           f"odometry offset 0 s: {n} turns matched in the log's first scans, too few to measure it")
    lags = np.round(np.arange(-MAX_LAG, MAX_LAG + 0.5 * STEP, STEP), 6)
    c = costs(t, theta, pairs, rot, lags)
    best = int(np.argmin(c))
    lag = float(lags[best])
    zero = float(np.median(np.abs(_differences(t, theta, pairs, rot, 0.0))))
    res = float(np.median(np.abs(_differences(t, theta, pairs, rot, lag))))
    if lag == 0.0 or c[best] > MIN_GAIN * c[np.argmin(np.abs(lags))]:
        return LagEstimate(0.0, n, zero, zero,
                           f"odometry offset 0 s: none explains the {n} turns matched clearly better "
                           f"(median difference {res:.4f} rad at {lag:+.2f} s, {zero:.4f} rad at 0)")
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    if abs(lag) < period:
        return LagEstimate(0.0, n, zero, zero,
                           f"odometry offset 0 s: the {n} turns matched put it at {lag:+.2f} s, within one scan "
                           f"period ({period:.2f} s), where the logger's pairing of scan and odometry leaves it")
    lead = "ahead of" if lag < 0 else "behind"
    return LagEstimate(lag, n, zero, res,
                       f"odometry offset {lag:+.2f} s (the odometry runs {abs(lag):.2f} s {lead} the laser): the "
                       f"scans' rotation over {n} turns differs from the odometry's by {res:.4f} rad (median), "
                       f"against {zero:.4f} rad with none")


class LaggedOdometry:
    """The scans of ``reader`` with ``odom`` taken from the odometry at ``stamp + lag`` (s): the stream's own
    odometry poses interpolated in time (x, y linearly, the heading unwrapped), held at the first or last
    pose beyond the stream's ends. A positive lag holds scans back until the odometry has reached their time."""

    def __init__(self, reader, lag: float):
        self.reader = reader
        self.lag = float(lag)
        self.stats = getattr(reader, "stats", None)

    def __getattr__(self, name):
        return getattr(self.reader, name)

    def __iter__(self):
        lag = self.lag
        hist = deque()       # (time, x, y, unwrapped heading) of the odometry, oldest first
        pending = deque()    # (time, scan) not yet given out
        last_t = -math.inf
        for scan in self.reader:
            t = max(float(scan.stamp), last_t)
            last_t = t
            o = np.asarray(scan.odom, dtype=np.float64)
            th = float(o[2])
            if hist:
                th = hist[-1][3] + math.remainder(th - hist[-1][3], 2 * math.pi)
            hist.append((t, float(o[0]), float(o[1]), th))
            pending.append((t, scan))
            while pending and pending[0][0] + lag <= t:
                yield self._emit(pending.popleft(), hist)
            # keep the samples the pending scans' times still need (one before the earliest)
            need = (pending[0][0] if pending else t) + lag
            while len(hist) > 2 and hist[1][0] <= need:
                hist.popleft()
        while pending:
            yield self._emit(pending.popleft(), hist)

    def _emit(self, item, hist):
        t, scan = item
        q = t + self.lag
        first, last = hist[0], hist[-1]
        if q <= first[0]:
            x, y, th = first[1:]
        elif q >= last[0]:
            x, y, th = last[1:]
        else:
            prev = first
            for h in hist:
                if h[0] >= q:
                    break
                prev = h
            f = (q - prev[0]) / (h[0] - prev[0]) if h[0] > prev[0] else 1.0
            x = prev[1] + f * (h[1] - prev[1])
            y = prev[2] + f * (h[2] - prev[2])
            th = prev[3] + f * (h[3] - prev[3])
        return dataclasses.replace(scan, odom=np.array([x, y, math.remainder(th, 2 * math.pi)]))
