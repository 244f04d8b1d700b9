"""Streaming reader of CARMEN logs (.clf, .log, optionally gzipped).

Conventions (see datasets/README.md):
- Timestamps are the ipc timestamps (third token from the end), kept as the printed string too.
- FLASER/RLASER lines carry no angles. Their beams cover 180 degrees, centred on the laser's forward axis:
  beam k of n is at (k - (n-1)/2) * step, with step = pi/(n-1) for odd n (181 -> -90..+90 degrees in 1 degree
  steps) and pi/n for even n (180 -> -89.5..+89.5). ``PARAM laser_front_laser_resolution`` (degrees), when
  present, sets the step of the front laser instead. ROBOTLASER1/2 lines state start angle and resolution.
- The laser's mounting pose in the robot frame is the relative pose between the laser pose and the robot
  (odometry) pose printed in the line. When the two are equal, ``PARAM robot_frontlaser_offset``
  (``robot_rearlaser_offset`` for RLASER, facing backwards) gives it.
- Odometry at a scan: the odometry pose printed in the laser line itself (``odom_source="line"``, the
  default; "auto" is the same): the pose the logger associated with that scan, which GMapping's reader
  takes too. ``odom_source="odom"`` interpolates the ODOM lines at the scan's timestamp instead (held at the
  first/last message outside their span; gaps longer than ``max_odom_gap`` are bridged and counted). The
  laser lines' odometry agrees better with the benchmark relations than the interpolated ODOM
  (docs/design.md); one source per log, since the two can disagree by most of a metre. ODOM lines are still
  read for their velocity (below).
- Reversing: an ODOM line's ``tv`` is the signed forward velocity. Some loggers advance the odometry pose
  along the heading while tv < 0 (the robot reversing), so the raw odometry is wrong by the reversed
  distance over those steps. With ``reverse_fix`` (default), a
  scan-to-scan odometry step whose forward part is positive while the ODOM velocities between the two scans
  average below -REVERSE_TV has its forward part mirrored, and the odometry continues from the mirrored pose
  (counted in ``stats.odom_source``). A log without such steps is read bit for bit as without the fix.
- Order: each laser stream (FLASER, RLASER, ...) is read in file order, the order its scans reached the logger,
  even where its timestamps step back: a logger that stamps buffered scans late prints stamps out of order,
  not scans (its odometry moves smoothly in file order and jumps back and forth in stamp order; see
  docs/design.md, "The scans' order"). Such steps are counted (``stats.stamps_back``). Several laser streams are merged by their stamps, each scan held at most
  ``reorder_window`` seconds of log time, so the file is streamed, never loaded whole.
"""

from __future__ import annotations

import bisect
import gzip
import math
import os
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from rbpf.errors import InputError, LogFormatError
from rbpf.logs.scan import Scan
from rbpf.poses import compose, inverse, relative, wrap

REVERSE_TV = 0.02   # m/s: ODOM velocities between two scans averaging below -this: the robot is reversing
LASER_TYPES = ("FLASER", "RLASER", "ROBOTLASER1", "ROBOTLASER2")


@dataclass

class ReadStats:
    """What a read saw: message counts, skipped lines by reason, odometry sources."""

    messages: Counter = field(default_factory=Counter)
    unknown: Counter = field(default_factory=Counter)
    skipped: Counter = field(default_factory=Counter)
    odom_source: Counter = field(default_factory=Counter)
    comments: int = 0
    scans: int = 0
    shared_stamp: int = 0      # scans kept although their timestamp reads as the previous scan's
    stamps_back: int = 0       # scans stamped before the scan before them in their stream (kept in file order)

    def as_dict(self) -> dict:
        return {
            "messages": dict(self.messages),
            "unknown_types_skipped": dict(self.unknown),
            "lines_skipped": dict(self.skipped),
            "odometry_source": dict(self.odom_source),
            "comments": self.comments,
            "scans": self.scans,
            "scans_sharing_a_timestamp": self.shared_stamp,
            "scans_stamped_before_the_previous": self.stamps_back,
        }

    def skipped_summary(self) -> str:
        if not self.skipped:
            return "no lines skipped"
        total = sum(self.skipped.values())
        parts = ", ".join(f"{n} {reason}" for reason, n in sorted(self.skipped.items()))
        return f"{total} lines skipped: {parts}"


def open_text_lines(path):
    """Yield (line_number, bytes) of a plain or gzipped file, checking the path first."""
    p = os.fspath(path)
    if not os.path.exists(p):
        raise InputError(f"{p}: no such file")
    if os.path.isdir(p):
        raise InputError(f"{p}: is a directory, expected a log file")
    try:
        raw = open(p, "rb")
    except OSError as e:
        raise InputError(f"{p}: cannot open: {e.strerror}") from None
    with raw:
        head = raw.read(2)
        raw.seek(0)
        # GzipFile is buffered in small chunks, so the lines before a cut in the stream still come through
        reader = gzip.GzipFile(fileobj=raw) if head == b"\x1f\x8b" else raw
        n = 0
        while True:
            try:
                line = reader.readline()
            except (EOFError, gzip.BadGzipFile, OSError, Exception) as e:  # zlib.error is not an OSError
                raise LogFormatError(p, n + 1, f"compressed stream is damaged or cut short ({e})", "gzip cut short") from None
            if not line:
                return
            n += 1
            yield n, line


class _Bad(Exception):
    def __init__(self, what, reason):
        self.what, self.reason = what, reason


def _floats(tokens, what):
    try:
        return np.array(tokens, dtype=np.float64)
    except ValueError:
        for t in tokens:
            try:
                float(t)
            except ValueError:
                raise _Bad(f"{what}: '{t[:20]}' is not a number", "non-numeric field") from None
        raise _Bad(f"{what}: not a number", "non-numeric field") from None


def _finite_pose(vals, what):
    if not np.all(np.isfinite(vals)):
        raise _Bad(f"{what} is not finite", "non-finite pose")
    return vals


def _add_odom(tok, odom_t, odom_p) -> float:
    """An ODOM line's pose and velocity, inserted in time order into ``odom_t`` / ``odom_p``; its time."""
    if len(tok) != 10:
        raise _Bad(f"ODOM: needs 10 fields, found {len(tok)}", "truncated line" if len(tok) < 10 else "extra fields")
    v = _floats([tok[1], tok[2], tok[3], tok[7], tok[4]], "ODOM field")
    _finite_pose(v[:3], "ODOM pose")
    tv = float(v[4]) if math.isfinite(v[4]) else 0.0
    t = float(v[3])
    i = bisect.bisect_right(odom_t, t) if odom_t and t < odom_t[-1] else len(odom_t)
    odom_t.insert(i, t)
    odom_p.insert(i, (v[0], v[1], v[2], tv))
    return t


class CarmenReader:
    """Iterate over the laser scans of a CARMEN log in the order they were taken (module docstring: Order).

    ``skip_bad_lines``: read on past malformed lines, counting them in ``stats.skipped`` by reason; without
    it the first malformed line raises LogFormatError("FILE:LINE: what is wrong").
    """

    def __init__(self, path, *, skip_bad_lines: bool = False, reorder_window: float = 5.0,
                 max_odom_gap: float = 1.0, odom_source: str = "line", reverse_fix: bool = True):
        if odom_source not in ("auto", "odom", "line"):
            raise ValueError(f"odom_source must be 'auto', 'odom' or 'line', got {odom_source!r}")
        self.odom_source = odom_source
        self.reverse_fix = reverse_fix
        self._rev = None
        self._fix = None
        self._fixed_prev = None
        self.path = os.fspath(path)
        self.skip_bad_lines = skip_bad_lines
        self.reorder_window = float(reorder_window)
        self.max_odom_gap = float(max_odom_gap)
        self.stats = ReadStats()
        self.params: dict[str, str] = {}
        self._angle_cache: dict[tuple, np.ndarray] = {}

    # ---- parsing of one line -------------------------------------------------------------------------
    def _angles(self, n: int, start: float, step: float) -> np.ndarray:
        key = (n, start, step)
        a = self._angle_cache.get(key)
        if a is None:
            a = start + step * np.arange(n, dtype=np.float64)
            a.setflags(write=False)
            self._angle_cache[key] = a
        return a

    def _flaser_angles(self, n: int, kind: str) -> np.ndarray:
        step = math.pi / (n - 1) if (n % 2 == 1 and n > 1) else math.pi / max(n, 1)
        if kind == "FLASER" and "laser_front_laser_resolution" in self.params:
            try:
                step = math.radians(float(self.params["laser_front_laser_resolution"]))
            except ValueError:
                pass
        if kind == "RLASER" and "laser_rear_laser_resolution" in self.params:
            try:
                step = math.radians(float(self.params["laser_rear_laser_resolution"]))
            except ValueError:
                pass
        return self._angles(n, -0.5 * (n - 1) * step, step)

    def _mount(self, laser, robot, kind):
        rel = relative(robot, laser)
        if abs(rel[0]) + abs(rel[1]) + abs(rel[2]) > 1e-4:
            return np.array(rel)
        key = "robot_rearlaser_offset" if kind == "RLASER" else "robot_frontlaser_offset"
        try:
            off = float(self.params.get(key, "0"))
        except ValueError:
            off = 0.0
        if not math.isfinite(off):
            off = 0.0
        return np.array([off, 0.0, math.pi if kind == "RLASER" else 0.0])

    def _parse_laser(self, kind, tok, lineno):
        if kind in ("FLASER", "RLASER"):
            if len(tok) < 2:
                raise _Bad(f"{kind}: truncated line, no beam count", "truncated line")
            try:
                n = int(tok[1])
            except ValueError:
                raise _Bad(f"{kind}: beam count '{tok[1][:20]}' is not an integer", "bad beam count") from None
            if n <= 0:
                raise _Bad(f"{kind}: beam count {n} must be positive", "bad beam count")
            need = n + 11
            if len(tok) != need:
                reason = "truncated line" if len(tok) < need else "extra fields"
                raise _Bad(f"{kind}: {n} beams need {need} fields, found {len(tok)}", reason)
            ranges = _floats(tok[2:2 + n], f"{kind} range reading")
            poses = _finite_pose(_floats(tok[2 + n:8 + n], f"{kind} pose"), f"{kind} pose")
            stamp_str = tok[8 + n]
            angles = self._flaser_angles(n, kind)
            max_range = math.nan
        else:  # ROBOTLASER1/2
            if len(tok) < 10:
                raise _Bad(f"{kind}: truncated line", "truncated line")
            head = _floats(tok[2:7], f"{kind} header")
            try:
                n = int(tok[8])
            except ValueError:
                raise _Bad(f"{kind}: beam count '{tok[8][:20]}' is not an integer", "bad beam count") from None
            if n <= 0 or len(tok) < 10 + n:
                raise _Bad(f"{kind}: beam count {n} does not fit the line ({len(tok)} fields)", "bad beam count")
            try:
                m = int(tok[9 + n])
            except ValueError:
                raise _Bad(f"{kind}: remission count '{tok[9 + n][:20]}' is not an integer", "bad beam count") from None
            need = 10 + n + m + 14
            if m < 0 or len(tok) != need:
                reason = "truncated line" if len(tok) < need else "extra fields"
                raise _Bad(f"{kind}: {n} beams and {m} remissions need {need} fields, found {len(tok)}", reason)
            ranges = _floats(tok[9:9 + n], f"{kind} range reading")
            p0 = 10 + n + m
            poses = _finite_pose(_floats(tok[p0:p0 + 6], f"{kind} pose"), f"{kind} pose")
            start, res, max_range = head[0], head[2], head[3]   # head[1], the field of view, follows from them
            if not (math.isfinite(start) and math.isfinite(res) and res != 0.0):
                raise _Bad(f"{kind}: start angle / resolution not usable", "bad angles")
            stamp_str = tok[-3]
            angles = self._angles(n, float(start), float(res))
        try:
            stamp = float(stamp_str)
        except ValueError:
            raise _Bad(f"{kind}: timestamp '{stamp_str[:20]}' is not a number", "non-numeric field") from None
        if not math.isfinite(stamp):
            raise _Bad(f"{kind}: timestamp is not finite", "non-finite timestamp")
        laser = tuple(poses[0:3])
        robot = tuple(poses[3:6])
        mount = self._mount(laser, robot, kind)
        return stamp, stamp_str, ranges.astype(np.float32), angles, mount, np.array(robot), float(max_range)

    # ---- the stream ----------------------------------------------------------------------------------
    def __iter__(self):
        odom_t: list[float] = []
        odom_p: list[tuple] = []
        streams: dict[str, deque] = {}   # each laser stream's scans not yet emitted, in file order
        newest = -math.inf
        last_str = None
        last_scan = None   # (ranges, robot pose) of the scan emitted last
        last_stamp: dict[str, float] = {}
        st = self.stats

        def emit(kind, item):
            nonlocal last_str, last_scan
            stamp, stamp_str, ranges, angles, mount, robot, max_range, lineno = item
            if stamp < last_stamp.get(kind, -math.inf):
                st.stamps_back += 1
            last_stamp[kind] = stamp
            if stamp_str == last_str:
                if np.array_equal(ranges, last_scan[0]) and np.array_equal(robot, last_scan[1]):
                    st.skipped["duplicate scan"] += 1
                    return None
                # the same printed time but another scan: a log whose timestamps are printed too coarsely
                # (csail's corrected log: "1.13486e+09" for every line) keeps its scans
                st.shared_stamp += 1
            if odom_t and self.odom_source == "odom":
                odom, how = self._odom_at(stamp, odom_t, odom_p)
                st.odom_source[how] += 1
            else:
                if self.odom_source == "odom":
                    raise InputError(f"{self.path}: odomSource = 'odom' but no ODOM line came before the scan "
                                     f"at line {lineno}")
                odom = robot
                st.odom_source["laser line"] += 1
            if odom_t and self.reverse_fix:
                odom = self._unreverse(stamp, odom, odom_t, odom_p)
            last_str, last_scan = stamp_str, (ranges, robot)
            # drop odometry that no later scan can need
            cut = bisect.bisect_left(odom_t, stamp - self.reorder_window - self.max_odom_gap)
            if cut > 1000:
                del odom_t[:cut - 1], odom_p[:cut - 1]
            st.scans += 1
            return Scan(stamp, stamp_str, ranges, angles, mount, odom, max_range, lineno)

        def due(final):
            """The stream whose first held scan goes next (the earliest stamp of the streams' first scans),
            once it is ``reorder_window`` behind the newest stamp read (or at the end), else None."""
            heads = [(q[0][0], kind) for kind, q in streams.items() if q]
            if not heads:
                return None
            stamp, kind = min(heads)
            return kind if final or stamp < newest - self.reorder_window else None

        for lineno, raw in self._lines():
            tok = self._tokens(lineno, raw)
            if not tok:
                continue
            kind = tok[0]
            try:
                if kind in LASER_TYPES:
                    stamp, stamp_str, ranges, angles, mount, robot, max_range = self._parse_laser(kind, tok, lineno)
                    st.messages[kind] += 1
                    streams.setdefault(kind, deque()).append(
                        (stamp, stamp_str, ranges, angles, mount, robot, max_range, lineno))
                    newest = max(newest, stamp)
                elif kind == "ODOM":
                    newest = max(newest, _add_odom(tok, odom_t, odom_p))
                    st.messages[kind] += 1
                elif kind == "PARAM":
                    if len(tok) < 3:
                        raise _Bad("PARAM: needs a name and a value", "truncated line")
                    self.params[tok[1]] = tok[2]
                    st.messages[kind] += 1
                else:
                    st.unknown[kind] += 1
                    continue
            except _Bad as b:
                self._bad(lineno, b.what, b.reason)
                continue
            while (ready := due(False)) is not None:
                s = emit(ready, streams[ready].popleft())
                if s is not None:
                    yield s
        while (ready := due(True)) is not None:
            s = emit(ready, streams[ready].popleft())
            if s is not None:
                yield s
        if st.scans == 0:
            raise InputError(f"{self.path}: no laser messages (FLASER, RLASER, ROBOTLASER1, ROBOTLASER2) could be read"
                             + (f"; {st.skipped_summary()}" if st.skipped else ""))

    def _tokens(self, lineno, raw):
        """The fields of a line, or None for a blank line, a comment or bytes that are not UTF-8 (counted)."""
        try:
            text = raw.decode("utf-8").strip()
        except UnicodeDecodeError:
            self._bad(lineno, "bytes that are not UTF-8", "not UTF-8")
            return None
        if text and text[0] == "#":
            self.stats.comments += 1
            return None
        return text.split() or None

    def _lines(self):
        """The file's lines; with skip_bad_lines a damaged compressed stream ends the read, counted."""
        try:
            yield from open_text_lines(self.path)
        except LogFormatError as e:
            if not (self.skip_bad_lines and e.reason == "gzip cut short"):
                raise
            self.stats.skipped["gzip cut short"] += 1

    def _bad(self, lineno, what, reason):
        if not self.skip_bad_lines:
            raise LogFormatError(self.path, lineno, what, reason)
        self.stats.skipped[reason] += 1

    def _tv_over(self, t0, t1, odom_t, odom_p):
        """The mean ODOM translational velocity of the messages in (t0, t1], else the one nearest t1."""
        i = bisect.bisect_right(odom_t, t0)
        j = bisect.bisect_right(odom_t, t1)
        if j > i:
            return sum(odom_p[q][3] for q in range(i, j)) / (j - i)
        if j == 0:
            return odom_p[0][3]
        if j == len(odom_t) or t1 - odom_t[j - 1] <= odom_t[j] - t1:
            return odom_p[j - 1][3]
        return odom_p[j][3]

    def _unreverse(self, stamp, odom, odom_t, odom_p):
        """Odometry that moves the robot forward while the ODOM velocity says it is reversing has that step's
        forward part mirrored. Nothing changes in a log without such steps."""
        prev = self._rev
        self._rev = (stamp, odom)
        if prev is None:
            return odom
        p_t, p_raw = prev
        reversing = self._tv_over(p_t, stamp, odom_t, odom_p) < -REVERSE_TV
        if self._fix is None and not reversing:
            return odom
        inc = relative(p_raw, odom)
        if reversing and inc[0] > 0.0:
            inc[0] = -inc[0]
            self.stats.odom_source["steps mirrored (reversing, tv < 0)"] += 1
            fixed = compose(self._fixed_prev if self._fix is not None else p_raw, inc)
            self._fix = compose(fixed, inverse(odom))
        elif self._fix is None:
            return odom
        else:
            fixed = compose(self._fix, odom)
        self._fixed_prev = fixed
        return fixed

    def _odom_at(self, t, odom_t, odom_p):
        """(pose, how) of the odometry at time t from the ODOM buffer (never empty here)."""
        i = bisect.bisect_right(odom_t, t)
        if i == 0:
            return np.array(odom_p[0][:3]), "ODOM held (before the first)"
        t0 = odom_t[i - 1]
        if t0 == t:
            return np.array(odom_p[i - 1][:3]), "ODOM interpolated"
        if i == len(odom_t):
            return np.array(odom_p[-1][:3]), "ODOM held (after the last)"
        t1 = odom_t[i]
        a = (t - t0) / (t1 - t0)
        p0, p1 = odom_p[i - 1], odom_p[i]
        how = "ODOM interpolated" if t1 - t0 <= self.max_odom_gap else "ODOM interpolated across a gap"
        return np.array([p0[0] + a * (p1[0] - p0[0]), p0[1] + a * (p1[1] - p0[1]),
                         wrap(p0[2] + a * wrap(p1[2] - p0[2]))]), how
