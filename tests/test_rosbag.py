"""ROS bags in and out: bags written by rosbags itself read back as the CARMEN source; the same SLAM result."""

import math

import numpy as np
import pytest

from rbpf.cli import main
from rbpf.config import Config
from rbpf.convert import convert
from rbpf.errors import InputError
from rbpf.logs import open_log
from rbpf.logs.rosbag import beam_angles, parse_stamp, stamp_string, yaw_of

pytest.importorskip("rosbags")


def same_scans(a, b, odom_atol=1e-15):
    assert len(a) == len(b) > 0
    for x, y in zip(a, b):
        assert x.stamp_str == y.stamp_str and x.stamp == y.stamp
        assert np.array_equal(x.ranges, y.ranges, equal_nan=True)
        assert np.array_equal(x.angles, y.angles)
        assert np.array_equal(x.laser_pose, y.laser_pose)
        assert np.allclose(x.odom, y.odom, rtol=0, atol=odom_atol)


@pytest.fixture(scope="module")
def bags(sim_drift, tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    log = str(sim_drift / "sim.clf")
    out = {}
    for name, to, storage in [("sqlite", "bag2", "sqlite3"), ("mcap", "bag2", "mcap"), ("ros1.bag", "bag1", "sqlite3")]:
        p = d / name
        convert(log, str(p), to, Config(), storage=storage)
        out[name] = p
    return log, out


@pytest.mark.parametrize("name", ["sqlite", "mcap", "ros1.bag"])
def test_bag_reads_back_as_the_carmen_log(bags, name):
    log, out = bags
    same_scans(list(open_log(log)), list(open_log(out[name])))


def test_bag_to_carmen_and_back(bags, tmp_path):
    log, out = bags
    clf = tmp_path / "back.clf"
    assert main(["convert", str(out["sqlite"]), "--to", "carmen", "--out", str(clf)]) == 0
    same_scans(list(open_log(log)), list(open_log(clf)))


def test_same_slam_result_from_bag_and_log(bags, tmp_path):
    log, out = bags
    args = ["--particles", "8", "--linearUpdate", "0.5", "--angularUpdate", "0.5", "--seed", "3"]
    assert main(["run", log, "--out", str(tmp_path / "clf")] + args) == 0
    assert main(["run", str(out["mcap"]), "--out", str(tmp_path / "bag")] + args) == 0
    assert (tmp_path / "clf" / "trajectory.txt").read_text() == (tmp_path / "bag" / "trajectory.txt").read_text()
    assert (tmp_path / "clf" / "config.toml").read_text() == (tmp_path / "bag" / "config.toml").read_text()
    assert main(["map", str(out["ros1.bag"]), "--out", str(tmp_path / "map")]) == 0
    assert (tmp_path / "map" / "map.pgm").exists()


def _handmade_bag(path, *, two_scan_topics=False, with_static=True, flipped=False, scans_only=False, mcap=False,
                  intensities=False, odom_topic=False, ros1=False, diagnostics=False):
    """A ROS 2 bag written here (``ros1``: a ROS 1 .bag): /scan (odd readings), odometry only on /tf, the mount
    on /tf_static; with ``scans_only``, /scan and an unrelated /rosout topic alone (``diagnostics``: and a
    /diagnostics topic); ``mcap``: the mcap storage instead of sqlite3; ``intensities``: scans with
    intensities; ``odom_topic``: the odometry on a nav_msgs/Odometry topic, no /tf; ``with_static`` False: no
    /tf_static topic at all."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:      # rosbags' ROS 1 store lacks tf2's TFMessage; a recorded bag carries its definition
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    def Header(stamp, frame_id):
        if ros1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
    V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    Tr, TFS, TFM = T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/TransformStamped"], T["tf2_msgs/msg/TFMessage"]
    LS = T["sensor_msgs/msg/LaserScan"]

    def hdr(t, frame):
        return Header(stamp=Time(sec=int(t), nanosec=int(round((t - int(t)) * 1e9))), frame_id=frame)

    def tf(t, parent, child, x, y, yaw, roll=0.0):
        cr, sr, cy, sy = math.cos(roll / 2), math.sin(roll / 2), math.cos(yaw / 2), math.sin(yaw / 2)
        q = Q(x=sr * cy, y=-sr * sy if roll else 0.0, z=cr * sy, w=cr * cy)
        return TFS(header=hdr(t, parent), child_frame_id=child, transform=Tr(translation=V(x=x, y=y, z=0.3), rotation=q))

    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3)
    with writer as w:
        cs = w.add_connection("/scan", LS.__msgtype__, typestore=ts)
        if scans_only:
            Str = T["std_msgs/msg/String"]
            cr = w.add_connection("/rosout", Str.__msgtype__, typestore=ts)
            w.write(cr, 100_000_000_000, serialize(Str(data="hello"), Str.__msgtype__))
        if diagnostics:
            DA, DS = T["diagnostic_msgs/msg/DiagnosticArray"], T["diagnostic_msgs/msg/DiagnosticStatus"]
            cd = w.add_connection("/diagnostics", DA.__msgtype__, typestore=ts)
            da = DA(header=hdr(100.0, ""), status=[DS(level=0, name="laser", message="ok", hardware_id="", values=[])])
            w.write(cd, 100_000_000_000, serialize(da, DA.__msgtype__))
        if two_scan_topics:
            w.add_connection("/scan_rear", LS.__msgtype__, typestore=ts)
        if not odom_topic:
            ct = w.add_connection("/tf", TFM.__msgtype__, typestore=ts)
        if with_static and not scans_only:
            cst = w.add_connection("/tf_static", TFM.__msgtype__, typestore=ts, **({"latching": 1} if ros1 else {}))
            st = TFM(transforms=[tf(100.0, "base_link", "laser", 0.2, -0.1, 0.05, roll=math.pi if flipped else 0.0)])
            w.write(cst, 100_000_000_000, serialize(st, TFM.__msgtype__))
        if odom_topic:
            Od = T["nav_msgs/msg/Odometry"]
            co = w.add_connection("/odom", Od.__msgtype__, typestore=ts)
        for k in range(0 if scans_only else 11):   # odometry at 10 Hz: x = t - 100, yaw = 0.1 (t - 100)
            t = 100.0 + 0.1 * k
            m = TFM(transforms=[tf(t, "odom", "base_link", t - 100.0, 0.0, 0.1 * (t - 100.0))])
            if odom_topic:
                tr = m.transforms[0]
                pose = T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](
                        x=tr.transform.translation.x, y=0.0, z=0.0), orientation=tr.transform.rotation),
                    covariance=np.zeros(36))
                twist = T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=V(x=0.0, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36))
                od = Od(header=hdr(t, "odom"), child_frame_id="base_link", pose=pose, twist=twist)
                w.write(co, int(round(t * 1e9)), serialize(od, Od.__msgtype__))
                continue
            w.write(ct, int(round(t * 1e9)), serialize(m, TFM.__msgtype__))
        for k in range(3):                     # scans between odometry samples
            t = 100.25 + 0.3 * k
            r = np.array([1.0, np.inf, np.nan, 0.01, 35.0, 2.5], dtype=np.float32)
            m = LS(header=hdr(t, "laser"), angle_min=-0.5, angle_max=0.5, angle_increment=0.2, time_increment=0.0,
                   scan_time=0.0, range_min=0.05, range_max=30.0, ranges=r,
                   intensities=np.full(r.size if intensities else 0, 100.0, np.float32))
            w.write(cs, int(round(t * 1e9)), serialize(m, LS.__msgtype__))


def test_odd_bag_readings_tf_odometry_and_mount(tmp_path):
    _handmade_bag(tmp_path / "b")
    scans = list(open_log(tmp_path / "b"))
    assert [s.stamp_str for s in scans] == ["100.250000", "100.550000", "100.850000"]
    s = scans[0]
    # inf -> range_max (a max-range reading that clears); NaN and below range_min -> ignored; 35 > range_max kept
    assert s.ranges[1] == 30.0 and np.isnan(s.ranges[2]) and np.isnan(s.ranges[3]) and s.ranges[4] == 35.0
    assert s.max_range == 30.0
    np.testing.assert_allclose(s.angles, -0.5 + 0.2 * np.arange(6), atol=1e-7)
    np.testing.assert_allclose(s.laser_pose, [0.2, -0.1, 0.05], atol=1e-9)
    for sc in scans:                           # odometry interpolated from /tf at the scan's stamp
        t = float(sc.stamp_str) - 100.0
        np.testing.assert_allclose(sc.odom, [t, 0.0, 0.1 * t], atol=1e-9)


def test_upside_down_laser_mirrors_the_beams(tmp_path):
    _handmade_bag(tmp_path / "b", flipped=True)
    s = next(iter(open_log(tmp_path / "b")))
    np.testing.assert_allclose(s.angles, -(-0.5 + 0.2 * np.arange(6)), atol=1e-7)
    # the mount is Rx(pi) Rz(0.05): yaw first, then a half turn about the base's x axis, so the laser looks
    # along -0.05 and scans clockwise: beam a points along -0.05 - a
    np.testing.assert_allclose(s.laser_pose, [0.2, -0.1, -0.05], atol=1e-7)


def test_missing_mount_uses_the_option(tmp_path):
    _handmade_bag(tmp_path / "b", with_static=False)
    r = open_log(tmp_path / "b")
    s = next(iter(r))
    assert np.array_equal(s.laser_pose, [0, 0, 0]) and "laserPose" in r.notes[0]
    s = next(iter(open_log(tmp_path / "b", laser_pose=(0.1, 0.0, 0.0))))
    assert np.array_equal(s.laser_pose, [0.1, 0, 0])


def test_ambiguous_scan_topic_lists_them(tmp_path, capsys):
    _handmade_bag(tmp_path / "b", two_scan_topics=True)
    assert main(["map", str(tmp_path / "b"), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "/scan, /scan_rear" in err and "--scanTopic" in err and "Traceback" not in err
    assert main(["map", str(tmp_path / "b"), "--out", str(tmp_path / "m"), "--scanTopic", "/scan"]) == 0


def test_wrong_topic_and_missing_bag(tmp_path, capsys):
    _handmade_bag(tmp_path / "b")
    with pytest.raises(InputError, match="no topic /laser; the bag has: /scan"):
        list(open_log(tmp_path / "b", scan_topic="/laser"))
    with pytest.raises(InputError, match="/tf is tf2_msgs/msg/TFMessage"):
        list(open_log(tmp_path / "b", scan_topic="/tf"))
    assert main(["map", str(tmp_path / "nothere.bag"), "--out", str(tmp_path / "m")]) == 2
    assert "nothere.bag" in capsys.readouterr().err


def test_stamps_and_angles_helpers():
    assert parse_stamp("976052857.435172") == (976052857, 435172000)
    assert stamp_string(976052857, 435172000) == "976052857.435172"
    assert stamp_string(1, 5) == "1.000000005"
    for t in np.linspace(-3.1, 3.1, 50):
        assert abs(yaw_of((0, 0, math.sin(t / 2), math.cos(t / 2))) - t) < 1e-15
    n = 361
    a = beam_angles(n, np.float32(-math.pi / 2), np.float32(math.pi / (n - 1)))
    assert np.array_equal(a, -math.pi / 2 + math.pi / (n - 1) * np.arange(n))


def test_bag_without_odometry(tmp_path, capsys):
    """A bag with only its scans (and an unrelated topic): a clear error where the run needs odometry, the
    scans at the origin where it does not."""
    _handmade_bag(tmp_path / "b", scans_only=True)
    with pytest.raises(InputError, match="no odometry.*--odometry none"):
        list(open_log(tmp_path / "b"))
    assert main(["map", str(tmp_path / "b"), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "no odometry" in err and "Traceback" not in err
    scans = list(open_log(tmp_path / "b", needs_odometry=False))
    assert [s.stamp_str for s in scans] == ["100.250000", "100.550000", "100.850000"]
    assert all(np.array_equal(s.odom, [0, 0, 0]) for s in scans)
    # rbpf run at the defaults says so and runs without odometry
    assert main(["run", str(tmp_path / "b"), "--out", str(tmp_path / "r"), "--particles", "2"]) == 0
    assert "--odometry none" in capsys.readouterr().err
    assert 'odometry = "none"' in (tmp_path / "r" / "config.toml").read_text()


def test_unreadable_bag_names_the_reason(tmp_path, capsys):
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    assert main(["map", str(bad), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "cannot open as a ROS bag: " in err and not err.rstrip().endswith("ROS bag:"), err


@pytest.mark.parametrize("shape", [{"mcap": True}, {"intensities": True}, {"odom_topic": True}])
def test_recorder_shapes_read_the_same_scans(tmp_path, shape):
    """Shapes real recorders make: mcap storage, scans with intensities, odometry on a topic without /tf (and
    so no mount on /tf_static either): the same scans and odometry as the plain handmade bag."""
    _handmade_bag(tmp_path / "plain")
    _handmade_bag(tmp_path / "b", **shape)
    want = list(open_log(tmp_path / "plain"))
    got = list(open_log(tmp_path / "b"))
    assert [s.stamp_str for s in got] == [s.stamp_str for s in want]
    for a, b in zip(got, want):
        np.testing.assert_allclose(a.odom, b.odom, atol=1e-9)
        assert np.array_equal(np.isnan(a.ranges), np.isnan(b.ranges))
        np.testing.assert_array_equal(a.ranges[~np.isnan(a.ranges)], b.ranges[~np.isnan(b.ranges)])


@pytest.mark.parametrize("shape", [{}, {"odom_topic": True}, {"with_static": False}, {"intensities": True}])
def test_ros1_recorder_shapes_read_as_the_ros2_bag(tmp_path, shape):
    """ROS 1 .bag files in the shapes rosbag record makes (written by rosbags' ROS 1 writer, not by rbpf):
    scans with odometry on /tf and the mount on /tf_static; odometry on a topic without /tf; /tf without
    /tf_static (the mount then from --laserPose, said in a note); scans with intensities. Each reads as the
    same bag written for ROS 2."""
    _handmade_bag(tmp_path / "two", **shape)
    _handmade_bag(tmp_path / "one.bag", ros1=True, **shape)
    want, got = open_log(tmp_path / "two"), open_log(tmp_path / "one.bag")
    same_scans(list(got), list(want), odom_atol=1e-9)
    assert got.notes == want.notes


def test_ros1_bag_of_scans_rosout_and_diagnostics_runs_without_odometry(tmp_path, capsys):
    """A ROS 1 bag with /scan, /rosout and /diagnostics only (no odometry, no tf): the run says so and runs
    with --odometry none; rbpf map stops with that advice; no traceback."""
    _handmade_bag(tmp_path / "b.bag", ros1=True, scans_only=True, diagnostics=True)
    assert main(["map", str(tmp_path / "b.bag"), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "no odometry" in err and "--odometry none" in err and "Traceback" not in err
    scans = list(open_log(tmp_path / "b.bag", needs_odometry=False))
    assert [s.stamp_str for s in scans] == ["100.250000", "100.550000", "100.850000"]
    assert main(["run", str(tmp_path / "b.bag"), "--out", str(tmp_path / "r"), "--particles", "2"]) == 0
    assert "--odometry none" in capsys.readouterr().err
