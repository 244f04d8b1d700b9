"""``--odometry none``: the filter on a log without odometry, each scan's motion predicted at constant velocity."""

import dataclasses
import math

import numpy as np
import pytest

from rbpf.cli import main
from rbpf.config import Config
from rbpf.accuracy import evaluate_files
from rbpf.pipeline import RunJob
from rbpf.prediction import ConstantVelocity

from conftest import without_odometry
from helpers import StopAt, odometry_error


@pytest.fixture(scope="module")
def bare(sim_drift, tmp_path_factory):
    """The drifting simulated log with its odometry removed, and the drifting odometry's own error."""
    d = tmp_path_factory.mktemp("bare")
    without_odometry(sim_drift / "sim.clf", d / "bare.clf")
    return d, odometry_error(sim_drift)


@pytest.fixture(scope="module")
def bare_run(bare):
    """``rbpf run --odometry none`` on the bare log (5 particles, seed 1) and what it printed."""
    import contextlib
    import io

    d, _ = bare
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["run", str(d / "bare.clf"), "--out", str(d / "run"), "--odometry", "none", "--particles", "5",
                     "--seed", "1"]) == 0
    return d / "run", err.getvalue()


def test_filter_without_odometry_maps_the_loop(sim_drift, bare, bare_run, capsys):
    d, wheel = bare
    run, printed = bare_run
    assert "maxRange" in printed and "never moves" not in printed       # what it printed, and no such warning
    est = evaluate_files(run / "trajectory.txt", sim_drift / "relations.txt")
    assert est["matched"] == wheel["matched"] > 0
    assert est["trans_mean"] < 0.05 and est["trans_mean"] < wheel["trans_mean"] / 10
    assert est["rot_mean"] < wheel["rot_mean"] / 5
    # and what the log's (all-zero) odometry would give the filter: nothing, it never moves
    assert main(["run", str(d / "bare.clf"), "--out", str(d / "zero"), "--particles", "10"]) == 0
    stuck = evaluate_files(d / "zero" / "trajectory.txt", sim_drift / "relations.txt")
    assert stuck["trans_mean"] > 10 * est["trans_mean"]
    assert "use --odometry none" in capsys.readouterr().err


def test_resume_without_odometry_equals_the_uninterrupted_run(bare, bare_run, tmp_path):
    d, _ = bare
    full, _ = bare_run
    cfg = Config(particles=5, odometry="none", seed=1)
    part = tmp_path / "part"
    RunJob(str(d / "bare.clf"), part, cfg, progress=False, stop=StopAt(120), checkpoint_every=10).run()
    assert (part / "trajectory.txt").read_bytes() != (full / "trajectory.txt").read_bytes()   # it did stop
    assert main(["run", "--resume", str(part)]) == 0
    assert (part / "trajectory.txt").read_bytes() == (full / "trajectory.txt").read_bytes()


class _Filter:
    """What the prediction reads of the filter: its last odometry pose, the best particle and the recent paths."""

    def __init__(self, last_odom, old, new, best=0):
        self.last_odom = None if last_odom is None else np.array(last_odom, dtype=float)
        self.n = 0 if old is None else len(old[0])
        self._old, self._new, self._best = old, new, best

    def best(self):
        return self._best

    def recent_paths(self, m):
        return (np.array(self._old[0]), np.array(self._old[1], dtype=float), np.array(self._new[0]),
                np.array(self._new[1], dtype=float))


@dataclasses.dataclass
class _Scan:
    stamp: float
    odom: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, 9.0))    # the log's: ignored


def test_each_particle_moves_at_its_own_recent_velocity():
    cv = ConstantVelocity(Config(odometry="none"))
    cv.smooth = cv.smooth_turn = 2
    for t in (0.0, 0.2, 0.4, 0.6):                      # scans 0..3 (replayed, as on resuming)
        scan, inc = cv(_Scan(t), None, live=False)
        assert scan.odom[0] == 9.0 and inc is None
    # particle 0 went from scan 1 to scan 3 (0.4 s) 0.2 m forward turning 0.1 rad, facing +y; particle 1 has a
    # path of one update (scan 2 to 3, 0.2 s): 0.05 m forward and 0.1 m to its left, facing -x
    old = ([1, 2], [[0.0, 0.0, math.pi / 2], [3.0, 3.0, math.pi]])
    new = ([3, 3], [[0.0, 0.2, math.pi / 2 + 0.1], [2.95, 2.9, math.pi]])
    pf = _Filter([5.0, 1.0, 0.0], old, new, best=1)
    scan, inc = cv(_Scan(0.8), pf)          # 0.2 s after scan 3
    np.testing.assert_allclose(inc, [[0.1, 0.0, 0.05], [0.05, 0.1, 0.0]], atol=1e-12)
    np.testing.assert_allclose(scan.odom, [5.05, 1.1, 0.0], atol=1e-12)    # the best particle's step
    # a gap is predicted over at most MAX_GAP seconds
    cv(_Scan(10.0), None, live=False)
    _, far = cv(_Scan(30.0), pf)
    assert far[0, 0] == pytest.approx(0.2 * ConstantVelocity.MAX_GAP / 0.4)
    # the first scan is the origin
    first, none = ConstantVelocity(Config(odometry="none"))(_Scan(1.0), _Filter(None, None, None))
    assert first.odom.tolist() == [0.0, 0.0, 0.0] and none is None


def test_no_odometry_has_no_poses_to_map_or_match_alone(bare, capsys):
    d, _ = bare
    for cmd in ("map", "odometry"):
        assert main([cmd, str(d / "bare.clf"), "--out", str(d / cmd), "--odometry", "none"]) == 2
        err = capsys.readouterr().err
        assert "odometry = 'none' gives no poses" in err and "Traceback" not in err


def test_bunched_stamps_give_way_to_the_scan_count():
    """A logger that stamps scans in bursts (many intervals of a millisecond, then long gaps): the prediction's
    clock is the scan count at the mean period, so a particle moving steadily per scan is predicted to move
    as much again, whatever the stamps; regular stamps stay the clock."""
    import numpy as np

    rng = np.random.default_rng(0)
    stamps = np.cumsum(np.where(rng.random(200) < 0.4, 0.001, 0.33))      # 40 % bunched
    cv = ConstantVelocity(Config(odometry="none"))
    cv.smooth = cv.smooth_turn = 2
    for t in stamps[:-1]:
        cv(_Scan(float(t)), None, live=False)
    n = len(stamps) - 1
    # one particle that moved 0.1 m and 0.02 rad a scan over its last two updates (scans n-3 .. n-1)
    old = ([n - 3], [[0.0, 0.0, 0.0]])
    new = ([n - 1], [[0.2, 0.0, 0.04]])
    pf = _Filter([0.2, 0.0, 0.04], old, new, best=0)
    _, inc = cv(_Scan(float(stamps[-1])), pf)
    assert cv.bunched > cv.UNRELIABLE * n
    np.testing.assert_allclose(inc, [[0.1, 0.0, 0.02]], atol=1e-12)
    regular = ConstantVelocity(Config(odometry="none"))
    for t in np.arange(100) * 0.2:
        regular(_Scan(float(t)), None, live=False)
    assert regular.bunched == 0
    np.testing.assert_array_equal(regular._clock(np.arange(100)), np.arange(100) * 0.2)
