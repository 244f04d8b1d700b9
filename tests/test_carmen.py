import gzip
import math

import numpy as np
import pytest

from rbpf.errors import InputError, LogFormatError
from rbpf.logs import open_log, range_limits


def _flaser(n, ranges, laser, odom, t):
    r = " ".join(f"{v:.2f}" for v in ranges)
    return (f"FLASER {n} {r} {laser[0]} {laser[1]} {laser[2]} {odom[0]} {odom[1]} {odom[2]} "
            f"{t} host {t}\n")


def _write(tmp_path, text, name="log.clf", gz=False):
    p = tmp_path / name
    if gz:
        with gzip.open(p, "wt") as f:
            f.write(text)
    else:
        p.write_text(text)
    return p


def test_flaser_angles_counts_and_stamp_strings(tmp_path):
    text = ("# comment\n## another\n#PARAM x\nPARAM robot_frontlaser_offset 0.0 nohost 0\n"
            + _flaser(180, [1.0] * 180, (0, 0, 0), (0, 0, 0), "100.000001") + "   \n"
            + _flaser(181, [2.0] * 181, (0, 0, 0), (0, 0, 0), "100.200000")
            + _flaser(361, [3.0] * 361, (0, 0, 0), (0, 0, 0), "100.400000   "))
    scans = list(open_log(_write(tmp_path, text)))
    assert [s.n_beams for s in scans] == [180, 181, 361]
    assert scans[0].stamp_str == "100.000001" and scans[0].stamp == pytest.approx(100.000001)
    a180, a181, a361 = (s.angles for s in scans)
    np.testing.assert_allclose(a180[[0, -1]], np.radians([-89.5, 89.5]))
    np.testing.assert_allclose(np.diff(a180), math.radians(1.0))
    np.testing.assert_allclose(a181[[0, 90, -1]], np.radians([-90, 0, 90]), atol=1e-12)
    np.testing.assert_allclose(a361[[0, -1]], np.radians([-90, 90]))
    assert scans[0].ranges.dtype == np.float32


def test_laser_offset_from_line_and_from_param(tmp_path):
    # robot at (1, 2) heading pi/2; laser 0.1 m behind it -> laser at (1, 1.9)
    a = _flaser(3, [1, 1, 1], (1.0, 1.9, math.pi / 2), (1.0, 2.0, math.pi / 2), "1.000000")
    s = list(open_log(_write(tmp_path, a)))[0]
    np.testing.assert_allclose(s.laser_pose, [-0.1, 0.0, 0.0], atol=1e-9)
    b = "PARAM robot_frontlaser_offset 0.25 nohost 0\n" + _flaser(3, [1, 1, 1], (0, 0, 0), (0, 0, 0), "1.000000")
    s = list(open_log(_write(tmp_path, b, "b.clf")))[0]
    np.testing.assert_allclose(s.laser_pose, [0.25, 0.0, 0.0])


def test_robotlaser_angles_from_line(tmp_path):
    n = 5
    r = " ".join(["1.5"] * n)
    line = (f"ROBOTLASER1 0 -0.5 1.0 0.25 20.0 0.01 0 {n} {r} 2 7 8 0.1 0 0 0 0 0 0 0 1 1 0 "
            "5.000000 host 5.0\n")
    s = list(open_log(_write(tmp_path, line)))[0]
    np.testing.assert_allclose(s.angles, [-0.5, -0.25, 0.0, 0.25, 0.5])
    assert s.max_range == 20.0
    np.testing.assert_allclose(s.laser_pose, [0.1, 0.0, 0.0])


def test_odometry_interpolated_from_odom_lines(tmp_path):
    text = ("ODOM 0.0 0.0 0.0 0 0 0 10.000000 h 0\n"
            + _flaser(3, [1, 1, 1], (9, 9, 0), (9, 9, 0), "10.250000")
            + "ODOM 1.0 2.0 0.4 0 0 0 11.000000 h 0\n")
    s = list(open_log(_write(tmp_path, text), odom_source="odom"))[0]
    np.testing.assert_allclose(s.odom, [0.25, 0.5, 0.1])


def test_odometry_from_laser_line_without_odom(tmp_path):
    text = _flaser(3, [1, 1, 1], (3.0, 4.0, 0.5), (3.0, 4.0, 0.5), "1.000000")
    r = open_log(_write(tmp_path, text))
    s = list(r)[0]
    np.testing.assert_allclose(s.odom, [3.0, 4.0, 0.5])
    assert r.stats.odom_source["laser line"] == 1


def test_a_laser_stream_keeps_its_file_order_and_duplicates_are_dropped(tmp_path):
    # a logger that stamps buffered scans late prints stamps out of order, not scans: the file's order stays,
    # each stamp that steps back is counted
    lines = [_flaser(3, [1, 1, 1], (k, 0, 0), (k, 0, 0), t) for k, t in
             enumerate(("1.000000", "1.500000", "1.200000", "2.000000", "2.000000", "1.900000"))]
    lines[4] = lines[3]                                  # the same scan twice
    r = open_log(_write(tmp_path, "".join(lines)))
    got = [s.stamp_str for s in r]
    assert got == ["1.000000", "1.500000", "1.200000", "2.000000", "1.900000"]
    assert r.stats.skipped["duplicate scan"] == 1
    assert r.stats.stamps_back == 2 and r.stats.as_dict()["scans_stamped_before_the_previous"] == 2


def test_laser_streams_are_merged_by_their_stamps(tmp_path):
    # the rear laser's lines come late in the file; each stream keeps its order, the two are merged by stamp
    front = [_flaser(3, [1, 1, 1], (0, 0, 0), (0, 0, 0), t) for t in ("1.000000", "2.000000", "3.000000")]
    rear = [_flaser(3, [2, 2, 2], (0, 0, 0), (0, 0, 0), t).replace("FLASER", "RLASER")
            for t in ("1.500000", "2.500000")]
    r = open_log(_write(tmp_path, front[0] + front[1] + rear[0] + front[2] + rear[1]))
    got = [(s.stamp_str, float(s.ranges[0])) for s in r]
    assert got == [("1.000000", 1.0), ("1.500000", 2.0), ("2.000000", 1.0), ("2.500000", 2.0), ("3.000000", 1.0)]
    assert r.stats.stamps_back == 0


def test_scans_that_only_share_a_printed_timestamp_are_kept(tmp_path):
    # csail's corrected log prints every timestamp as 1.13486e+09: its scans differ, so none is a duplicate
    lines = [_flaser(3, [1, 1, k], (k, 0, 0), (k, 0, 0), "1.13486e+09") for k in (1, 2, 2, 3)]
    r = open_log(_write(tmp_path, "".join(lines)))
    got = [s.odom[0] for s in r]
    assert got == [1.0, 2.0, 3.0]
    assert r.stats.skipped["duplicate scan"] == 1 and r.stats.shared_stamp == 2
    assert r.stats.as_dict()["scans_sharing_a_timestamp"] == 2


def test_gzip_is_read(tmp_path):
    text = _flaser(3, [1, 2, 3], (0, 0, 0), (0, 0, 0), "1.000000")
    s = list(open_log(_write(tmp_path, text, "a.clf.gz", gz=True)))
    assert len(s) == 1 and s[0].ranges.tolist() == [1, 2, 3]


def test_unknown_messages_counted(tmp_path):
    text = "TRUEPOS 1 2 3 4 5 6 7 h 8\nSYNC x\n" + _flaser(3, [1, 1, 1], (0, 0, 0), (0, 0, 0), "1.0")
    r = open_log(_write(tmp_path, text))
    list(r)
    assert r.stats.unknown == {"TRUEPOS": 1, "SYNC": 1}


@pytest.mark.parametrize("bad,what", [
    ("FLASER 180 1.0 2.0\n", "180 beams need 191 fields"),
    ("FLASER 3 1.0 x 2.0 0 0 0 0 0 0 1.0 h 1.0\n", "'x' is not a number"),
    ("FLASER 3 1 1 1 nan 0 0 0 0 0 1.0 h 1.0\n", "pose is not finite"),
    ("FLASER three 1 1 1\n", "beam count 'three'"),
    ("ODOM 1 2\n", "ODOM: needs 10 fields"),
    ("FLASER 3 1 1 1 0 0 0 0 0 0 1.0 h 1.0 7 7\n", "3 beams need 14 fields, found 16"),   # extra fields
    ("FLASER 5 1 1 1 0 0 0 0 0 0 1.0 h 1.0\n", "5 beams need 16 fields, found 14"),      # count > readings
    ("FLASER 3 1 1 1 0 inf 0 0 0 0 1.0 h 1.0\n", "pose is not finite"),
    ("ODOM 1 2 3 0 0 0 1.0 h \xff\xfe\n", "not UTF-8"),
])
def test_bad_line_error_names_file_and_line(tmp_path, bad, what):
    good = _flaser(3, [1, 1, 1], (0, 0, 0), (0, 0, 0), "0.500000")
    p = tmp_path / "log.clf"
    p.write_bytes((good + bad).encode("latin-1"))
    with pytest.raises(LogFormatError) as e:
        list(open_log(p))
    assert str(e.value).startswith(f"{p}:2: ")
    assert what in str(e.value)
    r = open_log(p, skip_bad_lines=True)
    assert len(list(r)) == 1
    assert sum(r.stats.skipped.values()) == 1


def test_empty_and_missing(tmp_path):
    with pytest.raises(InputError, match="no laser messages"):
        list(open_log(_write(tmp_path, "")))
    with pytest.raises(InputError, match="no laser messages"):        # odometry only
        list(open_log(_write(tmp_path, "ODOM 1 2 3 0 0 0 1.0 h 1.0\nODOM 1 2 3 0 0 0 2.0 h 2.0\n", "odom.clf")))
    with pytest.raises(InputError, match="no such file"):
        list(open_log(tmp_path / "nope.clf"))
    with pytest.raises(InputError, match="is a directory"):
        list(open_log(tmp_path))


def test_range_limits_detect_no_return_value(tmp_path):
    lines = [_flaser(4, [1.0, 81.83, 7.3, 2.0], (0, 0, 0), (0, 0, 0), f"{k}.000000") for k in range(1, 30)]
    mr, mu = range_limits(_write(tmp_path, "".join(lines)))
    assert mr == pytest.approx(81.83, abs=1e-4)
    assert mu == 8.0


def test_odom_source_line_and_odom(tmp_path):
    text = ("ODOM 0.0 0.0 0.0 0 0 0 10.000000 h 0\n"
            + _flaser(3, [1, 1, 1], (9, 9, 0), (9, 9, 0), "10.250000")
            + "ODOM 1.0 2.0 0.4 0 0 0 11.000000 h 0\n")
    p = _write(tmp_path, text)
    for src in ("line", "auto"):
        s = list(open_log(p, odom_source=src))[0]
        np.testing.assert_allclose(s.odom, [9, 9, 0])
    s = list(open_log(p))[0]
    np.testing.assert_allclose(s.odom, [9, 9, 0])
    q = _write(tmp_path, _flaser(3, [1, 1, 1], (0, 0, 0), (0, 0, 0), "1.0"), "q.clf")
    with pytest.raises(InputError, match="no ODOM line"):
        list(open_log(q, odom_source="odom"))


def _reversing_log(tmp_path, corrupt: bool, name: str):
    """The robot drives 1 m forward along x at 0.5 m/s, then 0.5 m back at -0.5 m/s; ODOM at 10 Hz, a scan
    at 5 Hz. ``corrupt``: the logged pose keeps advancing while reversing (as fr079's odometry does)."""
    lines, x = [], 0.0
    for k in range(31):
        t = 100.0 + 0.1 * k
        tv = 0.5 if k <= 20 else -0.5
        if k > 0:
            x += 0.05 if (tv > 0 or corrupt) else -0.05
        lines.append(f"ODOM {x:.6f} 0.000000 0.000000 {tv} 0.0 0.0 {t:.6f} host {t:.6f}\n")
        if k % 2 == 0:
            lines.append(_flaser(180, [2.0] * 180, (x, 0, 0), (x, 0, 0), f"{t + 1e-4:.6f}"))
    return _write(tmp_path, "".join(lines), name)


def test_odometry_advancing_while_reversing_is_mirrored(tmp_path):
    bad = _reversing_log(tmp_path, corrupt=True, name="bad.clf")
    reader = open_log(bad)
    xs = np.array([s.odom[0] for s in reader])
    # forward to 1.0 m, then back to 0.5 m: the true motion
    truth = np.array([min(0.1 * k, 2.0 - 0.1 * k) for k in range(16)])
    np.testing.assert_allclose(xs, truth, atol=0.011)      # the scans sit 0.1 ms after their ODOM line
    assert reader.stats.odom_source["steps mirrored (reversing, tv < 0)"] == 5
    # without the fix the raw odometry runs on to 1.5 m
    raw = np.array([s.odom[0] for s in open_log(bad, reverse_fix=False)])
    assert raw[-1] == pytest.approx(1.5, abs=0.011)


def test_odometry_that_does_reverse_is_read_unchanged(tmp_path):
    good = _reversing_log(tmp_path, corrupt=False, name="good.clf")
    a = np.array([s.odom for s in open_log(good)])
    b = np.array([s.odom for s in open_log(good, reverse_fix=False)])
    assert np.array_equal(a, b)
    assert a[-1, 0] == pytest.approx(0.5, abs=0.011)


def test_odometry_gap_is_bridged_and_counted(tmp_path):
    # ODOM at 10 Hz, then nothing for 4 s: a scan inside the gap gets the pose interpolated across it,
    # counted as such; the scans around it are interpolated as usual
    lines = [f"ODOM {0.1 * k:.3f} 0 0 0 0 0 {10 + 0.1 * k:.6f} h 0\n" for k in range(11)]
    lines += [_flaser(3, [1, 1, 1], (0, 0, 0), (0, 0, 0), "10.550000"),
              _flaser(3, [1, 1, 1], (0, 0, 0), (0, 0, 0), "13.000000")]
    lines += [f"ODOM {3.0 + 0.1 * k:.3f} 0 0 0 0 0 {15 + 0.1 * k:.6f} h 0\n" for k in range(11)]
    lines += [_flaser(3, [1, 1, 1], (0, 0, 0), (0, 0, 0), "15.550000")]
    r = open_log(_write(tmp_path, "".join(lines)), odom_source="odom")
    scans = list(r)
    # x = 1.0 at 11 s and 3.0 at 15 s: 2.0 at 13 s
    np.testing.assert_allclose([s.odom[0] for s in scans], [0.55, 2.0, 3.55], atol=1e-9)
    assert r.stats.odom_source["ODOM interpolated across a gap"] == 1
    assert r.stats.odom_source["ODOM interpolated"] == 2
