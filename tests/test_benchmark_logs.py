"""The public benchmark logs in ../shared/datasets (skipped, with the reason, where they are absent)."""

import numpy as np
import pytest

from conftest import shared_log
from rbpf.logs import open_log, range_limits


@pytest.mark.parametrize("parts,scans,beams,back", [
    (("intel", "intel.clf"), 13631, {180}, 631),
    (("fr079", "fr079.clf"), 4934, {360}, 0),
    (("csail", "mit-csail.clf"), 1988, {361}, 0),
])
def test_reads_the_whole_log_in_the_order_taken(parts, scans, beams, back):
    # Intel's logger stamped buffered scans late: its stamps step back 631 times while its scans, in file
    # order, move smoothly. Between consecutive scans in the order read, the odometry jumps (turns by over
    # 0.2 rad or moves over 0.3 m) no more often than in stamp order: on Intel 2 times against 249
    r = open_log(shared_log(*parts))
    got = list(r)
    assert len(got) == scans and {s.n_beams for s in got} == beams
    assert not r.stats.skipped
    assert r.stats.stamps_back == back

    def jumps(scans_):
        odom = np.array([s.odom for s in scans_])
        d = np.diff(odom, axis=0)
        return int(np.sum((np.abs(np.angle(np.exp(1j * d[:, 2]))) > 0.2) | (np.hypot(d[:, 0], d[:, 1]) > 0.3)))

    in_stamp_order = sorted(got, key=lambda s: s.stamp)
    assert jumps(got) <= jumps(in_stamp_order)
    if back:
        assert jumps(got) <= 5 and jumps(in_stamp_order) > 200


def test_fr079_laser_offset_and_limits():
    p = shared_log("fr079", "fr079.clf")
    s = next(iter(open_log(p)))
    assert s.laser_pose[0] == pytest.approx(-0.04, abs=1e-4)
    mr, mu = range_limits(p)
    assert mr == pytest.approx(81.91, abs=1e-3) and mu < mr


def test_mit_csail_has_no_odom_lines():
    r = open_log(shared_log("csail", "mit-csail.clf"))
    for _ in r:
        pass
    assert r.stats.odom_source == {"laser line": 1988}
