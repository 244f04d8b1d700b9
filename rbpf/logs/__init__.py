"""Log readers. Every reader yields :class:`rbpf.logs.scan.Scan` records in the order the scans were taken."""

from __future__ import annotations

import math

import numpy as np

from rbpf.logs.scan import Scan

__all__ = ["Scan", "open_log", "range_choice", "range_limits"]


def open_log(path, *, skip_bad_lines: bool = False, odom_source: str = "line", scan_topic: str = "",
             odom_topic: str = "", base_frame: str = "", laser_pose=None, reverse_fix: bool = True,
             needs_odometry: bool = True):
    """The reader for a log path, chosen from the path: a ROS 1 ``.bag``, a ROS 2 bag folder (or its .db3 /
    .mcap file), else a CARMEN text log, plain or gzipped. ``odom_source`` (CARMEN): "line" (the laser lines'
    own odometry; "auto" is the same) or "odom" (ODOM lines interpolated at the scans' times);
    ``reverse_fix`` (CARMEN): odometry steps that advance while the ODOM velocity is negative are mirrored
    (see :mod:`rbpf.logs.carmen`). The topics, base frame and laser pose are for bags (see
    :mod:`rbpf.logs.rosbag`); a bag without odometry is read, every scan at the origin, only where
    ``needs_odometry`` is false."""
    from rbpf.logs.rosbag import is_bag

    if is_bag(path):
        from rbpf.logs.rosbag import BagReader

        return BagReader(path, skip_bad_lines=skip_bad_lines, scan_topic=scan_topic, odom_topic=odom_topic,
                         base_frame=base_frame, laser_pose=laser_pose, needs_odometry=needs_odometry)
    from rbpf.logs.carmen import CarmenReader

    return CarmenReader(path, skip_bad_lines=skip_bad_lines, odom_source=odom_source, reverse_fix=reverse_fix)


def count_scans(path, **source) -> int | None:
    """The number of laser messages in a log, for a progress bar's total (None where it cannot be told
    cheaply); a CARMEN log is read once through, a bag's index gives it."""
    from rbpf.logs.rosbag import is_bag

    try:
        if is_bag(path):
            from rosbags.highlevel import AnyReader

            from rbpf.logs.rosbag import SCAN_TYPE, _bag_root

            with AnyReader([_bag_root(path)]) as r:
                topic = source.get("scan_topic") or None
                return sum(c.msgcount for c in r.connections
                           if c.msgtype == SCAN_TYPE and (topic is None or c.topic == topic)) or None
        import gzip

        from rbpf.logs.carmen import LASER_TYPES

        heads = tuple(t.encode() + b" " for t in LASER_TYPES)
        with open(path, "rb") as raw:
            f = gzip.GzipFile(fileobj=raw) if raw.read(2) == b"\x1f\x8b" else raw
            raw.seek(0)
            return sum(1 for line in f if line.startswith(heads)) or None
    except Exception:
        return None


TOP_SHARE = 1e-3          # the largest reading, repeated by this share of the readings, is a no-return code
NO_RETURN_SHARE = 5e-3    # a value below it repeated by this share is a candidate code ...
NO_RETURN_GAP = 1e-3      # ... when fewer than this share of the readings lie between it and the codes above
TAIL_GAP = 5.0            # m: real readings beyond a gap this wide ...
TAIL_SHARE = 1e-4         # ... that fewer than this share of them pass are strays, not the laser's reach


def range_limits(path, *, skip_bad_lines: bool = False, head_scans: int = 1000, **source):
    """(maxRange, maxUrange) read off the first ``head_scans`` scans of a log; :func:`range_choice` says how."""
    mr, mu, _ = range_choice(path, skip_bad_lines=skip_bad_lines, head_scans=head_scans, **source)
    return mr, mu


def range_choice(path, *, skip_bad_lines: bool = False, head_scans: int = 1000, **source):
    """(maxRange, maxUrange, why) from the first ``head_scans`` scans of a log.

    maxRange: the lowest "no return" code, a value that repeats often (``NO_RETURN_SHARE`` of the readings or
    more) at the top of the readings, with next to nothing between it and the highest one (81.83, 81.91, 50.0,
    32.767 are all seen, and one logger writes two codes beside a stated maximum between them); else the
    laser's stated maximum (ROBOTLASER); else just above the largest reading. A stated maximum above the
    lowest code is lowered to it: readings at the code are no-returns, not walls 80 m away.
    maxUrange: the largest real reading below maxRange, rounded up to the next metre, leaving out strays
    beyond a gap of ``TAIL_GAP`` m that fewer than ``TAIL_SHARE`` of the real readings pass.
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
        return 80.0, 80.0, "no readings in the log's first scans: 80 m"
    allr = np.concatenate(tops)
    code = _no_return_code(allr)
    if code is not None and (not stated or code <= float(np.median(stated))):
        max_range = code
        why = f"maxRange {max_range:g} m: the log's no-return code ({np.mean(allr >= code - 1e-3):.1%} of readings)"
    elif stated:
        max_range = float(np.median(stated))
        why = f"maxRange {max_range:g} m: the laser's stated maximum"
    else:
        max_range = float(allr.max()) + 0.01
        why = f"maxRange {max_range:g} m: above the largest reading (no no-return code)"
    real = np.sort(allr[allr < max_range - 1e-3])
    if not real.size:
        return max_range, max_range, why + f"; maxUrange {max_range:g} m: no real reading"
    top = _tail_cut(real)
    max_urange = min(max_range, float(math.ceil(top)))
    why += f"; maxUrange {max_urange:g} m: the largest real reading ({top:g} m) rounded up"
    if top < real[-1]:
        why += f", {real.size - np.searchsorted(real, top, side='right')} stray readings up to {real[-1]:g} m left out"
    return max_range, max_urange, why


def _no_return_code(readings):
    """The lowest no-return code: the top value when it repeats (TOP_SHARE of the readings or more), else the
    largest value that repeats often (NO_RETURN_SHARE) with next to nothing (NO_RETURN_GAP) above it; then
    down through frequent values within a metre with next to nothing between. None when there is none."""
    vals, counts = np.unique(readings, return_counts=True)
    n = readings.size
    frequent = np.nonzero(counts >= NO_RETURN_SHARE * n)[0]
    if counts[-1] >= TOP_SHARE * n:
        lowest = vals.size - 1
    elif frequent.size and counts[frequent[-1] + 1:].sum() < NO_RETURN_GAP * n:
        lowest = frequent[-1]
    else:
        return None
    for f in frequent[::-1]:
        if f >= lowest:
            continue
        if counts[f + 1:lowest].sum() >= NO_RETURN_GAP * n or vals[lowest] - vals[f] > 1.0:
            break
        lowest = f
    return float(vals[lowest])


def _tail_cut(real):
    """The largest of the sorted real readings, strays beyond a wide gap at the very top left out."""
    few = max(1, int(TAIL_SHARE * real.size))
    gaps = np.diff(real[-few - 1:])
    wide = np.nonzero(gaps > TAIL_GAP)[0]
    if not wide.size:
        return float(real[-1])
    return float(real[-few - 1:][wide[0]])
