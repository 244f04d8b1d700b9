"""Log readers. Every reader yields :class:`rbpf.logs.scan.Scan` records in time order."""

from __future__ import annotations

import math

import numpy as np

from rbpf.logs.scan import Scan

__all__ = ["Scan", "open_log", "range_limits"]


def open_log(path, *, skip_bad_lines: bool = False, odom_source: str = "auto"):
    """The reader for a log path (CARMEN text logs, plain or gzipped). ``odom_source``: "auto" (ODOM lines
    where the log has them, else the laser lines' odometry), "odom" or "line"."""
    from rbpf.logs.carmen import CarmenReader

    return CarmenReader(path, skip_bad_lines=skip_bad_lines, odom_source=odom_source)


def range_limits(path, *, skip_bad_lines: bool = False, head_scans: int = 1000):
    """(maxRange, maxUrange) read off the first ``head_scans`` scans of a log.

    maxRange: the laser's stated maximum (ROBOTLASER), else the "no return" value when one value repeats
    at the top of the readings (81.83, 81.91, 50.0, 32.767 are all seen), else just above the largest reading.
    maxUrange: the largest real reading below maxRange, rounded up to the next metre, capped at maxRange.
    """
    reader = open_log(path, skip_bad_lines=skip_bad_lines)
    tops = []
    stated = []
    for k, s in enumerate(reader):
        r = s.ranges[np.isfinite(s.ranges) & (s.ranges > 0)]
        if math.isfinite(s.max_range) and s.max_range > 0:
            stated.append(s.max_range)
        if r.size:
            tops.append(r)
        if k + 1 >= head_scans:
            break
    if not tops:
        return 80.0, 80.0
    allr = np.concatenate(tops)
    if stated:
        max_range = float(np.median(stated))
    else:
        top = float(allr.max())
        frac = np.mean(allr >= top - 1e-3)
        max_range = top if frac >= 1e-3 else top + 0.01
    real = allr[allr < max_range - 1e-3]
    max_urange = min(max_range, float(math.ceil(real.max()))) if real.size else max_range
    return max_range, max_urange
