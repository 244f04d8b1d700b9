"""Log readers. Every reader yields :class:`rbpf.logs.scan.Scan` records in time order."""

from __future__ import annotations

import math

import numpy as np

from rbpf.logs.scan import Scan

__all__ = ["Scan", "open_log", "range_limits"]


def open_log(path, *, skip_bad_lines: bool = False, odom_source: str = "line", scan_topic: str = "",
             odom_topic: str = "", base_frame: str = "", laser_pose=None, reverse_fix: bool = True):
    """The reader for a log path, chosen from the path: a ROS 1 ``.bag``, a ROS 2 bag folder (or its .db3 /
    .mcap file), else a CARMEN text log, plain or gzipped. ``odom_source`` (CARMEN): "line" (the laser lines'
    own odometry; "auto" is the same) or "odom" (ODOM lines interpolated at the scans' times);
    ``reverse_fix`` (CARMEN): odometry steps that advance while the ODOM velocity is negative are mirrored
    (see :mod:`rbpf.logs.carmen`). The topics, base frame and laser pose are for bags (see
    :mod:`rbpf.logs.rosbag`)."""
    from rbpf.logs.rosbag import is_bag

    if is_bag(path):
        from rbpf.logs.rosbag import BagReader

        return BagReader(path, skip_bad_lines=skip_bad_lines, scan_topic=scan_topic, odom_topic=odom_topic,
                         base_frame=base_frame, laser_pose=laser_pose)
    from rbpf.logs.carmen import CarmenReader

    return CarmenReader(path, skip_bad_lines=skip_bad_lines, odom_source=odom_source, reverse_fix=reverse_fix)


def range_limits(path, *, skip_bad_lines: bool = False, head_scans: int = 1000, **source):
    """(maxRange, maxUrange) read off the first ``head_scans`` scans of a log.

    maxRange: the laser's stated maximum (ROBOTLASER), else the "no return" value when one value repeats
    at the top of the readings (81.83, 81.91, 50.0, 32.767 are all seen; a few stray readings above it do not
    count), else just above the largest reading.
    maxUrange: the largest real reading below maxRange, rounded up to the next metre, capped at maxRange.
    """
    reader = open_log(path, skip_bad_lines=skip_bad_lines, **source)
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
        if frac < 1e-3:
            # a few stray readings far beyond the laser's reach must not hide its no-return value: the largest
            # value that repeats often (>= 0.5 % of the readings) with almost nothing (< 0.1 %) above it
            vals, counts = np.unique(allr, return_counts=True)
            often = np.nonzero(counts >= 0.005 * allr.size)[0]
            if often.size and counts[often[-1] + 1:].sum() < 1e-3 * allr.size:
                max_range = float(vals[often[-1]])
    real = allr[allr < max_range - 1e-3]
    max_urange = min(max_range, float(math.ceil(real.max()))) if real.size else max_range
    return max_range, max_urange
