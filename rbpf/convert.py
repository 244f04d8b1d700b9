"""``rbpf convert``: CARMEN logs to ROS bags and back.

To a bag (ROS 2 by default, sqlite3 or mcap storage; or ROS 1): per scan, a ``sensor_msgs/LaserScan`` on
``/scan`` (frame ``laser``), a ``nav_msgs/Odometry`` on ``/odom`` and the transform odom -> base_link on
``/tf``, all stamped with the scan's time; the laser's mounting once on ``/tf_static``. ``range_max`` is the
log's maximum range (stated, or inferred as ``rbpf run`` does), readings are written as they are.

To CARMEN: one ``ROBOTLASER1`` line per scan (start angle, resolution and maximum range kept), laser and robot
poses from the odometry and the mount, readings printed so that they read back as the same float32.
"""

from __future__ import annotations

import math
import os

import numpy as np

from rbpf.errors import InputError, OutputError
from rbpf.logs.rosbag import parse_stamp, usual_steps


def _mount_of(scans_mounts):
    m = np.median(np.asarray(scans_mounts), axis=0)
    spread = float(np.max(np.abs(np.asarray(scans_mounts) - m))) if len(scans_mounts) else 0.0
    return m, spread


def _typestore(version: int):
    """rosbags' message types of ROS 1 (noetic) or ROS 2 (humble), with tf2's TFMessage."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:          # the ROS 1 store lacks it
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


def _writer(path, ros1: bool, storage: str):
    """A rosbags writer of a ROS 1 .bag or a ROS 2 bag folder (sqlite3 or mcap storage)."""
    if ros1:
        from rosbags.rosbag1 import Writer

        return Writer(path)
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
    return Writer(path, version=9, storage_plugin=plugin)


def write_bag(scans, path, *, version: int = 2, storage: str = "sqlite3", max_range: float,
              frames=("odom", "base_link", "laser"), topics=("/scan", "/odom")) -> dict:
    """Write ``scans`` (a list of Scan) as a ROS bag; returns what was written."""
    if not scans:
        raise InputError("nothing to convert: the log has no scans")
    odom_frame, base_frame, laser_frame = frames
    scan_topic, odom_topic = topics
    if os.path.exists(path):
        raise OutputError(f"{path}: exists already; a bag is never overwritten")
    ts = _typestore(version)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Vec3, Quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    Point, Pose = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Pose"]
    Transform, TFS = T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/TransformStamped"]
    TFMessage, LaserScan = T["tf2_msgs/msg/TFMessage"], T["sensor_msgs/msg/LaserScan"]
    Odometry = T["nav_msgs/msg/Odometry"]
    PWC, TWC = T["geometry_msgs/msg/PoseWithCovariance"], T["geometry_msgs/msg/TwistWithCovariance"]
    Twist = T["geometry_msgs/msg/Twist"]
    ros1 = version == 1

    def header(sec, nsec, frame, seq=0):
        if ros1:
            return Header(seq=seq, stamp=Time(sec=sec, nanosec=nsec), frame_id=frame)
        return Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame)

    def quat(theta):
        return Quat(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))

    mount, spread = _mount_of([s.laser_pose for s in scans])
    cov = np.zeros(36, dtype=np.float64)
    zero = Vec3(x=0.0, y=0.0, z=0.0)

    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    with _writer(path, ros1, storage) as writer:
        c_scan = writer.add_connection(scan_topic, LaserScan.__msgtype__, typestore=ts)
        c_odom = writer.add_connection(odom_topic, Odometry.__msgtype__, typestore=ts)
        c_tf = writer.add_connection("/tf", TFMessage.__msgtype__, typestore=ts)
        kw = {"latching": 1} if ros1 else {}
        c_static = writer.add_connection("/tf_static", TFMessage.__msgtype__, typestore=ts, **kw)
        sec0, nsec0 = parse_stamp(scans[0].stamp_str)
        t0 = sec0 * 1_000_000_000 + nsec0
        st = TFMessage(transforms=[TFS(header=header(sec0, nsec0, base_frame), child_frame_id=laser_frame,
                                       transform=Transform(translation=Vec3(x=float(mount[0]), y=float(mount[1]),
                                                                            z=0.0),
                                                           rotation=quat(float(mount[2]))))])
        writer.write(c_static, t0, ser(st, TFMessage.__msgtype__))
        for i, s in enumerate(scans):
            sec, nsec = parse_stamp(s.stamp_str)
            t = sec * 1_000_000_000 + nsec
            a = s.angles
            inc = step_of(a)
            msg = LaserScan(header=header(sec, nsec, laser_frame, i), angle_min=float(a[0]), angle_max=float(a[-1]),
                            angle_increment=inc, time_increment=0.0, scan_time=0.0, range_min=0.0,
                            range_max=float(max_range), ranges=np.asarray(s.ranges, dtype=np.float32),
                            intensities=np.zeros(0, dtype=np.float32))
            writer.write(c_scan, t, ser(msg, LaserScan.__msgtype__))
            x, y, th = (float(v) for v in s.odom)
            pose = Pose(position=Point(x=x, y=y, z=0.0), orientation=quat(th))
            od = Odometry(header=header(sec, nsec, odom_frame, i), child_frame_id=base_frame,
                          pose=PWC(pose=pose, covariance=cov), twist=TWC(twist=Twist(linear=zero, angular=zero),
                                                                          covariance=cov))
            writer.write(c_odom, t, ser(od, Odometry.__msgtype__))
            tf = TFMessage(transforms=[TFS(header=header(sec, nsec, odom_frame), child_frame_id=base_frame,
                                           transform=Transform(translation=Vec3(x=x, y=y, z=0.0),
                                                               rotation=quat(th)))])
            writer.write(c_tf, t, ser(tf, TFMessage.__msgtype__))
    return {"scans": len(scans), "mount": [float(v) for v in mount], "mount_spread": spread,
            "range_max": float(max_range)}


def step_of(angles) -> float:
    """The float64 step s with angles[0] + s * arange(n) == angles, when one of the usual forms gives it."""
    a = np.asarray(angles, dtype=np.float64)
    n = a.shape[0]
    if n < 2:
        return 0.0
    cands = [a[1] - a[0], (a[-1] - a[0]) / (n - 1)] + usual_steps(n, a[1] - a[0])
    idx = np.arange(n, dtype=np.float64)
    for c in cands:
        if np.array_equal(a[0] + c * idx, a):
            return float(c)
    return float(cands[1])


def _f32(v) -> str:
    """Shortest text that reads back as the same float32."""
    return np.format_float_positional(np.float32(v), unique=True, trim="-")


def _f64(v) -> str:
    return repr(float(v))


def write_carmen(scans, path, *, max_range: float) -> dict:
    """Write ``scans`` as a CARMEN log of ROBOTLASER1 lines (atomically)."""
    from rbpf.outputs import atomic_open
    from rbpf.poses import compose

    if not scans:
        raise InputError("nothing to convert: the bag has no usable scans")
    with atomic_open(path) as f:
        f.write("# written by rbpf convert: ROBOTLASER1 per scan, robot pose = odometry\n")
        f.write("# ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode "
                "num_readings [ranges] num_remissions laser_x laser_y laser_theta robot_x robot_y robot_theta "
                "tv rv forward_safety_dist side_safty_dist turn_axis timestamp hostname logger_timestamp\n")
        for s in scans:
            a = s.angles
            n = a.shape[0]
            res = step_of(a)
            fov = res * (n - 1)
            laser = compose(s.odom, s.laser_pose)
            mr = s.max_range if math.isfinite(s.max_range) else max_range
            parts = ["ROBOTLASER1", "0", _f64(a[0]), _f64(fov), _f64(res), _f64(mr), "0.01", "0", str(n)]
            parts += [_f32(r) if np.isfinite(r) else ("nan" if np.isnan(r) else "inf") for r in s.ranges]
            parts += ["0"]
            parts += [_f64(v) for v in laser] + [_f64(v) for v in s.odom]
            parts += ["0", "0", "0", "0", "0", s.stamp_str, "rbpf", s.stamp_str]
            f.write(" ".join(parts) + "\n")
    return {"scans": len(scans)}


def convert(log, out, to: str, cfg, skip_bad_lines: bool = False, storage: str = "sqlite3") -> dict:
    from rbpf.logs import open_log
    from rbpf.prepare import effective_config, resolve_log

    log = resolve_log(log)
    cfg = effective_config(cfg, log, skip_bad_lines)
    reader = open_log(log, skip_bad_lines=skip_bad_lines, **cfg.source_options())
    scans = list(reader)
    if to in ("bag2", "bag1"):
        info = write_bag(scans, out, version=2 if to == "bag2" else 1, storage=storage, max_range=cfg.maxRange)
    elif to == "carmen":
        info = write_carmen(scans, out, max_range=cfg.maxRange)
    else:
        raise InputError(f"--to {to}: expected bag2, bag1 or carmen")
    info.update(read=reader.stats.as_dict(), notes=list(getattr(reader, "notes", [])))
    return info
