"""The public benchmark logs in ../shared/datasets (skipped, with the reason, where they are absent)."""

import pytest

from conftest import shared_log
from rbpf.logs import open_log, range_limits


@pytest.mark.parametrize("parts,scans,beams", [
    (("intel", "intel.clf"), 13631, {180}),
    (("fr079", "fr079.clf"), 4934, {360}),
    (("csail", "mit-csail.clf"), 1988, {361}),
])
def test_reads_the_whole_log(parts, scans, beams):
    r = open_log(shared_log(*parts))
    n = 0
    last = -1e18
    seen = set()
    for s in r:
        assert s.stamp >= last
        last = s.stamp
        seen.add(s.n_beams)
        n += 1
    assert n == scans and seen == beams
    assert not r.stats.skipped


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
