"""ROS bags in, without ROS: ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or mcap), via ``rosbags``.

Scans come from ``sensor_msgs/LaserScan``; odometry from ``nav_msgs/Odometry`` or, when a bag has none, from
``/tf`` (the transform odom -> base frame); the laser's mounting from ``/tf_static`` (the chain from the base
frame to the scan's ``frame_id``), else from the ``laserPose`` option, else the base frame itself (noted in the
stats). Timestamps are the message headers'. Odometry is interpolated at each scan's stamp (an odometry
message with exactly the scan's stamp is used as it is).

LaserScan readings: +inf means no return within range (REP 117) and becomes ``range_max``, a max-range reading
that clears free space; NaN, -inf and readings below ``range_min`` are invalid and ignored. A laser mounted
upside down (its z axis pointing down in the base frame) has its beam angles mirrored.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from rbpf.errors import InputError, LogFormatError, NoOdometryError
from rbpf.logs.carmen import ReadStats
from rbpf.logs.scan import Scan
from rbpf.poses import wrap

SCAN_TYPE = "sensor_msgs/msg/LaserScan"
ODOM_TYPE = "nav_msgs/msg/Odometry"
TF_TYPE = "tf2_msgs/msg/TFMessage"
BASE_FRAMES = ("base_footprint", "base_link")


def is_bag(path) -> bool:
    """A ROS 1 bag file, or a ROS 2 bag: a folder with metadata.yaml, or a .db3 / .mcap file in one."""
    p = Path(os.fspath(path))
    if p.suffix == ".bag":
        return True
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix in (".db3", ".mcap")


def _bag_root(path) -> Path:
    p = Path(os.fspath(path))
    if p.suffix in (".db3", ".mcap") and p.is_file():
        if not (p.parent / "metadata.yaml").is_file():
            raise InputError(f"{p}: a ROS 2 storage file without the bag's metadata.yaml beside it; "
                             f"give the bag folder")
        return p.parent
    return p


def stamp_string(sec: int, nanosec: int) -> str:
    """A header stamp as text: microseconds (as CARMEN prints them) when exact, else nanoseconds."""
    if nanosec % 1000 == 0:
        return f"{sec}.{nanosec // 1000:06d}"
    return f"{sec}.{nanosec:09d}"


def parse_stamp(text: str) -> tuple[int, int]:
    """(sec, nanosec) of a decimal timestamp string, exactly (no float rounding)."""
    t = text.strip()
    neg = t.startswith("-")
    if neg:
        raise ValueError(f"negative timestamp {text!r}")
    whole, _, frac = t.partition(".")
    frac = (frac + "000000000")[:9]
    return int(whole or "0"), int(frac)


def yaw_of(q) -> float:
    """Yaw of a quaternion (x, y, z, w). For a pure yaw (z = sin(t/2), w = cos(t/2)), the float64 angle whose
    quaternion is exactly this one is preferred among the few nearest, so angles written from float64 read back
    bit for bit."""
    x, y, z, w = q
    th = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    if x == 0.0 and y == 0.0:
        lo = hi = th
        for _ in range(3):
            for c in (lo, hi):
                if math.sin(c / 2) == z and math.cos(c / 2) == w:
                    return c
            lo, hi = math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf)
    return th


def _rot(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _float64_of(v32: float, candidates) -> float:
    """The float64 a float32 field was rounded from, when it is one of the usual values; else the float32."""
    f = np.float32(v32)
    for c in candidates:
        if np.float32(c) == f:
            return float(c)
    return float(f)


def usual_steps(n: int, approx: float) -> list:
    """Angular steps a laser of n beams is commonly given with (pi/n, pi/(n-1), 2pi/n, 2pi/(n-1), and
    ``approx`` rounded to 1e-4 degrees), both signs."""
    out = [math.pi / n, math.pi / max(n - 1, 1), 2 * math.pi / n, 2 * math.pi / max(n - 1, 1),
           math.radians(round(math.degrees(approx), 4))]
    return out + [-c for c in out]


def beam_angles(n: int, angle_min: float, inc: float) -> np.ndarray:
    """Beam angles from LaserScan's float32 angle_min / angle_increment. The usual increments
    (:func:`usual_steps`) and the centred start are recovered in full float64, so a CARMEN log written to a bag
    and read back has the very same angles."""
    step = _float64_of(inc, usual_steps(n, float(np.float32(inc))))
    starts = [-0.5 * (n - 1) * step, -math.pi, -0.5 * math.pi, 0.0, -0.5 * n * step]
    start = _float64_of(angle_min, starts)
    return start + step * np.arange(n, dtype=np.float64)


class _Odometry:
    """Odometry poses by time: exact lookup of a stamp, else linear interpolation (yaw unwrapped)."""

    def __init__(self, stamps_ns, poses):
        order = np.argsort(np.asarray(stamps_ns, dtype=np.int64), kind="stable")
        self.t = np.asarray(stamps_ns, dtype=np.int64)[order]
        self.p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)[order]
        self.exact = defaultdict(list)
        for i, t in enumerate(self.t.tolist()):
            self.exact[t].append(i)
        self.used = defaultdict(int)

    def __len__(self):
        return int(self.t.shape[0])

    def at(self, t_ns: int):
        """(pose, gap in seconds to the nearest odometry sample)."""
        hits = self.exact.get(t_ns)
        if hits:
            k = self.used[t_ns]
            self.used[t_ns] = k + 1
            return self.p[hits[min(k, len(hits) - 1)]].copy(), 0.0
        j = int(np.searchsorted(self.t, t_ns))
        if j == 0:
            return self.p[0].copy(), (self.t[0] - t_ns) * 1e-9
        if j >= self.t.shape[0]:
            return self.p[-1].copy(), (t_ns - self.t[-1]) * 1e-9
        t0, t1 = self.t[j - 1], self.t[j]
        a = (t_ns - t0) / float(t1 - t0)
        p0, p1 = self.p[j - 1], self.p[j]
        d = p1 - p0
        d[2] = wrap(d[2])
        p = p0 + a * d
        p[2] = wrap(p[2])
        return p, min(t_ns - t0, t1 - t_ns) * 1e-9


class _NoOdometry:
    """A bag without odometry, read for a run that needs none (``--odometry none`` or ``kiss-icp``): every
    scan at the origin."""

    def __len__(self):
        return 1

    def at(self, t_ns: int):
        return np.zeros(3), 0.0


class BagReader:
    """Iterate over the LaserScan messages of a ROS 1 or ROS 2 bag as :class:`Scan` records, in time order.

    ``scan_topic`` / ``odom_topic``: the topics, or found when the bag has exactly one of each type.
    ``base_frame``: the robot frame (default: the Odometry messages' child frame, else base_footprint or
    base_link). ``laser_pose``: (x, y, theta) of the laser in the base frame when /tf_static lacks it.
    ``skip_bad_lines``: skip messages that cannot be decoded or used, counting them by reason.
    """

    def __init__(self, path, *, skip_bad_lines: bool = False, scan_topic: str | None = None,
                 odom_topic: str | None = None, base_frame: str | None = None, laser_pose=None,
                 max_odom_gap: float = 1.0, needs_odometry: bool = True):
        self.path = os.fspath(path)
        self.root = _bag_root(path)
        if not self.root.exists():
            raise InputError(f"{self.path}: no such bag")
        self.skip_bad_lines = skip_bad_lines
        self.scan_topic = scan_topic or None
        self.odom_topic = odom_topic or None
        self.base_frame = base_frame or None
        self.laser_pose = None if laser_pose is None else np.asarray(laser_pose, dtype=np.float64)
        self.max_odom_gap = float(max_odom_gap)
        self.needs_odometry = bool(needs_odometry)
        self.stats = ReadStats()
        self.notes: list[str] = []

    # ---- opening -------------------------------------------------------------------------------------
    def _open(self):
        try:
            from rosbags.highlevel import AnyReader
            from rosbags.typesys import Stores, get_typestore
        except ImportError:  # pragma: no cover - rosbags is a dependency
            raise InputError("reading ROS bags needs the 'rosbags' package: pip install rosbags") from None
        try:
            reader = AnyReader([self.root], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as e:
            raise InputError(f"{self.path}: cannot open as a ROS bag: {type(e).__name__}"
                             + (f": {e}" if str(e) else "")) from None
        return reader

    def _choose(self, reader, msgtype, given, what, option):
        topics = sorted({c.topic for c in reader.connections if c.msgtype == msgtype})
        listing = ", ".join(f"{c.topic} ({c.msgtype})" for c in sorted(reader.connections, key=lambda c: c.topic))
        if given:
            if given not in {c.topic for c in reader.connections}:
                raise InputError(f"{self.path}: no topic {given}; the bag has: {listing or 'no topics'}")
            kinds = {c.msgtype for c in reader.connections if c.topic == given}
            if msgtype not in kinds:
                raise InputError(f"{self.path}: topic {given} is {', '.join(sorted(kinds))}, not {msgtype}")
            return given
        if len(topics) == 1:
            return topics[0]
        if not topics:
            return None
        raise InputError(f"{self.path}: {len(topics)} {what} topics ({', '.join(topics)}); choose one with "
                         f"{option}")

    def _bad(self, topic, index, what, reason):
        if not self.skip_bad_lines:
            raise LogFormatError(f"{self.path}", index, f"{topic} message {index}: {what}", reason)
        self.stats.skipped[reason] += 1

    def _deserialize(self, reader, conn, raw, index):
        try:
            return reader.deserialize(raw, conn.msgtype)
        except Exception as e:
            self._bad(conn.topic, index, f"cannot be decoded ({type(e).__name__}: {e})", "undecodable message")
            return None

    # ---- transforms and odometry ---------------------------------------------------------------------
    def _read_aux(self, reader, scan_topic, odom_topic):
        """Odometry samples, static transforms (child -> (parent, R, t)) and the dynamic /tf edges to base."""
        conns = [c for c in reader.connections
                 if (odom_topic and c.topic == odom_topic) or c.msgtype == TF_TYPE]
        odo_t, odo_p, child_frames = [], [], set()
        static = {}
        dynamic = defaultdict(list)         # (parent, child) -> [(t_ns, pose2d)]
        count = defaultdict(int)
        if not conns:                       # rosbags reads every message for an empty list
            return odo_t, odo_p, child_frames, static, dynamic
        for conn, _, raw in reader.messages(connections=conns):
            count[conn.topic] += 1
            msg = self._deserialize(reader, conn, raw, count[conn.topic])
            if msg is None:
                continue
            if conn.msgtype == ODOM_TYPE:
                p = msg.pose.pose
                pose = (p.position.x, p.position.y, yaw_of((p.orientation.x, p.orientation.y, p.orientation.z,
                                                            p.orientation.w)))
                if not all(math.isfinite(v) for v in pose):
                    self._bad(conn.topic, count[conn.topic], "odometry pose is not finite", "non-finite pose")
                    continue
                odo_t.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
                odo_p.append(pose)
                child_frames.add(msg.child_frame_id)
                self.stats.messages["Odometry"] += 1
            elif conn.msgtype == TF_TYPE:
                is_static = conn.topic.endswith("tf_static")
                for tf in msg.transforms:
                    tr, q = tf.transform.translation, tf.transform.rotation
                    quat = (q.x, q.y, q.z, q.w)
                    t = np.array([tr.x, tr.y, tr.z])
                    parent, child = tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/")
                    if is_static:
                        static[child] = (parent, _rot(quat), t)
                    else:
                        dynamic[(parent, child)].append(
                            (tf.header.stamp.sec * 1_000_000_000 + tf.header.stamp.nanosec,
                             (tr.x, tr.y, yaw_of(quat))))
                self.stats.messages["tf_static" if is_static else "tf"] += 1
        return odo_t, odo_p, child_frames, static, dynamic

    def _mount(self, static, base, laser_frame):
        """(x, y, theta) of the laser in the base frame and whether it is upside down, from /tf_static."""
        R = np.eye(3)
        t = np.zeros(3)
        f = laser_frame
        seen = set()
        while f != base:
            if f not in static or f in seen:
                return None
            seen.add(f)
            parent, Rp, tp = static[f]
            # pose of f in parent: (Rp, tp); chain: laser in parent = Rp @ (laser in f) + tp
            t = Rp @ t + tp
            R = Rp @ R
            f = parent
        flipped = R[2, 2] < 0
        return np.array([t[0], t[1], math.atan2(R[1, 0], R[0, 0])]), flipped

    # ---- the stream ----------------------------------------------------------------------------------
    def __iter__(self):
        reader = self._open()
        try:
            yield from self._scans(reader)
        finally:
            reader.close()

    def _scans(self, reader):
        scan_topic = self._choose(reader, SCAN_TYPE, self.scan_topic, "LaserScan", "--scanTopic")
        if scan_topic is None:
            listing = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections}))
            raise InputError(f"{self.path}: no sensor_msgs/LaserScan topic; the bag has: {listing or 'no topics'}")
        odom_topic = self._choose(reader, ODOM_TYPE, self.odom_topic, "Odometry", "--odomTopic")
        odo_t, odo_p, child_frames, static, dynamic = self._read_aux(reader, scan_topic, odom_topic)
        base = self.base_frame
        if base is None:
            if len(child_frames) == 1:
                base = next(iter(child_frames)).lstrip("/")
            else:
                children = {c for (_, c) in dynamic} | set(static) | {p for p, *_ in static.values()}
                base = next((b for b in BASE_FRAMES if b in children), "base_link")
        if odom_topic is not None:
            odom = _Odometry(odo_t, odo_p)
            self.stats.odom_source[f"topic {odom_topic}"] += 1
        else:
            edges = [(p, c) for (p, c) in dynamic if c == base and p != "map"]
            if edges:
                samples = dynamic[edges[0]]
                odom = _Odometry([s[0] for s in samples], [s[1] for s in samples])
                self.stats.odom_source[f"/tf {edges[0][0]} -> {base}"] += 1
            elif not self.needs_odometry:
                odom = _NoOdometry()
                self.stats.odom_source["none in the bag"] += 1
            else:
                raise NoOdometryError(f"{self.path}: no odometry: no nav_msgs/Odometry topic and no /tf transform "
                                 f"to the base frame '{base}' (set --baseFrame; for a laser without odometry "
                                 f"use --odometry none)")
        if len(odom) == 0:
            raise InputError(f"{self.path}: the odometry topic {odom_topic} has no usable messages")
        conns = [c for c in reader.connections if c.topic == scan_topic]
        mounts: dict[str, tuple] = {}
        index = 0
        pending = []
        for conn, _, raw in reader.messages(connections=conns):
            index += 1
            msg = self._deserialize(reader, conn, raw, index)
            if msg is None:
                continue
            scan = self._scan(msg, index, scan_topic, odom, static, base, mounts)
            if scan is not None:
                pending.append(scan)
        # header stamps, not bag record times, order the scans
        pending.sort(key=lambda s: s[0])
        for _, scan in pending:
            self.stats.scans += 1
            yield scan

    def _scan(self, msg, index, topic, odom, static, base, mounts):
        n = len(msg.ranges)
        if n == 0:
            self._bad(topic, index, "no readings", "no readings")
            return None
        if not (math.isfinite(msg.angle_min) and math.isfinite(msg.angle_increment) and msg.angle_increment != 0):
            self._bad(topic, index, "angle_min / angle_increment not usable", "bad angles")
            return None
        t_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        frame = msg.header.frame_id.lstrip("/")
        if frame not in mounts:
            m = self._mount(static, base, frame)
            if m is None:
                if self.laser_pose is not None:
                    m = (self.laser_pose, False)
                    self.notes.append(f"laser frame '{frame}' not in /tf_static; laserPose {tuple(self.laser_pose)} used")
                else:
                    m = (np.zeros(3), False)
                    self.notes.append(f"laser frame '{frame}' not linked to '{base}' in /tf_static; the laser is "
                                      f"taken to sit at the base frame (set --laserPose x,y,theta)")
            mounts[frame] = m
        mount, flipped = mounts[frame]
        ranges = np.array(msg.ranges, dtype=np.float32)
        rmax = float(np.float32(msg.range_max))
        ranges[np.isposinf(ranges)] = rmax if math.isfinite(rmax) and rmax > 0 else np.nan
        ranges[~np.isfinite(ranges)] = np.nan
        if msg.range_min > 0:
            ranges[ranges < np.float32(msg.range_min)] = np.nan
        angles = beam_angles(n, float(msg.angle_min), float(msg.angle_increment))
        if flipped:
            angles = -angles
        pose, gap = odom.at(t_ns)
        if gap > self.max_odom_gap:
            self.stats.skipped["no odometry near the scan"] += 1
            return None
        self.stats.messages["LaserScan"] += 1
        stamp_str = stamp_string(msg.header.stamp.sec, msg.header.stamp.nanosec)
        return t_ns, Scan(stamp=float(stamp_str), stamp_str=stamp_str, ranges=ranges,
                          angles=angles, laser_pose=np.array(mount, dtype=np.float64), odom=pose,
                          max_range=rmax if math.isfinite(rmax) and rmax > 0 else math.nan, line=index)
