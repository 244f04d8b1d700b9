"""The odometry's time offset: the stream that applies it against plain interpolation, the estimate on
synthetic turns and on simulated logs whose odometry runs ahead of the laser."""

import math

import numpy as np
import pytest

from rbpf import lag
from rbpf.logs.scan import Scan


def _scans(stamps, odom):
    z = np.zeros(3)
    return [Scan(float(t), f"{t:.6f}", np.ones(3, np.float32), np.zeros(3), z, np.asarray(o, float), math.nan, k + 1)
            for k, (t, o) in enumerate(zip(stamps, odom))]


def _reference(stamps, odom, shift):
    """Plain interpolation over the whole stream, the heading unwrapped, held at the ends."""
    t = np.asarray(stamps)
    th = np.unwrap(odom[:, 2])
    q = np.clip(t + shift, t[0], t[-1])
    out = np.stack([np.interp(q, t, odom[:, 0]), np.interp(q, t, odom[:, 1]), np.interp(q, t, th)], axis=1)
    out[:, 2] = np.remainder(out[:, 2] + np.pi, 2 * np.pi) - np.pi
    return out


@pytest.mark.parametrize("shift", [0.37, -0.52, 1.9, 0.0])
def test_lagged_stream_equals_plain_interpolation(shift):
    rng = np.random.default_rng(5)
    stamps = np.cumsum(rng.uniform(0.05, 0.3, 200)) + 100.0
    odom = np.cumsum(rng.normal(0, 0.2, (200, 3)), axis=0)
    odom[:, 2] = np.remainder(odom[:, 2] * 4 + np.pi, 2 * np.pi) - np.pi     # headings that cross +-pi
    got = np.array([s.odom for s in lag.LaggedOdometry(_scans(stamps, odom), shift)])
    want = _reference(stamps, odom, shift)
    assert got.shape == want.shape
    d = got - want
    d[:, 2] = np.remainder(d[:, 2] + np.pi, 2 * np.pi) - np.pi
    assert np.abs(d).max() < 1e-9
    # every scan given out once, in order, its other fields untouched
    assert [s.line for s in lag.LaggedOdometry(_scans(stamps, odom), shift)] == list(range(1, 201))


def _turning(t):
    """A heading whose turn rate varies smoothly (up to about 0.8 rad/s), with still stretches."""
    rate = 0.5 * np.sin(0.7 * t) + 0.3 * np.sin(1.9 * t + 1.0)
    rate = np.where(np.abs(rate) > 0.25, rate, 0.0)
    return np.cumsum(rate) * (t[1] - t[0])


@pytest.mark.parametrize("true_lag", [-0.3, 0.0, 0.45, 0.12])
def test_decide_finds_the_offset_of_synthetic_turns(true_lag):
    fine = np.arange(-5.0, 125.0, 0.001)
    heading = _turning(fine)
    t = np.arange(0.0, 120.0, 0.2)
    theta = np.interp(t, fine, heading)
    rng = np.random.default_rng(1)
    pairs = np.array([(k, k + 1) for k in range(t.size - 1) if abs(theta[k + 1] - theta[k]) >= lag.TURN * 0.5])
    # the scans' own rotation: the true heading, of which the odometry gives the value true_lag later
    tru = np.interp(t - true_lag, fine, heading)
    rot = tru[pairs[:, 1]] - tru[pairs[:, 0]] + rng.normal(0, 0.003, pairs.shape[0])
    rot[::10] += rng.normal(0, 0.3, rot[::10].size)        # a tenth of the matches wrong
    est = lag.decide(t, theta, pairs, rot)
    if abs(true_lag) < 0.2:      # within one scan period: measured, and the odometry left as logged
        assert est.seconds == 0.0, est
        assert not true_lag or f"{-true_lag:+.2f} s, within one scan period" in est.why, est
    else:
        assert abs(est.seconds - (-true_lag)) <= 0.02, est
    assert est.pairs == pairs.shape[0]
    few = lag.decide(t, theta, pairs[:lag.MIN_PAIRS - 1], rot[:lag.MIN_PAIRS - 1])
    assert few.seconds == 0.0 and "too few" in few.why


@pytest.mark.parametrize("true_lag", [-0.6, 0.0])
def test_estimate_on_a_simulated_log(true_lag, tmp_path):
    from rbpf.logs import open_log
    from rbpf.sim import SimConfig, simulate

    info = simulate(tmp_path, SimConfig(seed=2, loops=1, odom_lag=true_lag))
    est = lag.estimate(open_log(info["log"]), 81.91, 30.0)
    assert abs(est.seconds - true_lag) <= 0.06, est


def test_filter_on_a_log_whose_odometry_runs_ahead(tmp_path):
    """Odometry 0.6 s ahead of the laser (the robot turns in place at 0.6 rad/s at the corners): measured and
    applied at the defaults, the filter is as good as on a log without the offset; taken as logged, the
    proposal starts each turn's match a third of a radian off."""
    from rbpf.config import Config
    from rbpf.accuracy import evaluate_files
    from rbpf.pipeline import RunJob
    from rbpf.sim import SimConfig, simulate

    info = simulate(tmp_path / "sim", SimConfig(seed=1, loops=1, odom_lag=-0.6))
    rel = str(tmp_path / "sim" / "relations.txt")
    m = RunJob(info["log"], tmp_path / "measured", Config(particles=10), progress=False).run()
    assert abs(m["odometry_lag"]["applied"] + 0.6) <= 0.06, m["odometry_lag"]
    RunJob(info["log"], tmp_path / "as_logged", Config(particles=10, odomLag=0.0), progress=False).run()
    measured = evaluate_files(tmp_path / "measured" / "trajectory.txt", rel)["trans_mean"]
    as_logged = evaluate_files(tmp_path / "as_logged" / "trajectory.txt", rel)["trans_mean"]
    assert measured <= 0.08 and measured <= as_logged / 2, (measured, as_logged)


def test_a_log_is_measured_once_a_process_until_it_changes(tmp_path, monkeypatch):
    """A second run on the same log takes the first one's estimate; a log rewritten in place is measured
    again."""
    import os
    import shutil

    from rbpf.config import Config
    from rbpf.prepare import _lag_estimate, measured_lag, sample_log_path

    calls = []
    real = lag.estimate
    monkeypatch.setattr(lag, "estimate", lambda *a: calls.append(1) or real(*a))
    _lag_estimate.cache_clear()
    log = str(tmp_path / "sample.clf.gz")
    shutil.copy(sample_log_path(), log)
    cfg = Config(maxRange=50.0, maxUrange=30.0)
    first, est = measured_lag(cfg, log)
    again, est2 = measured_lag(cfg, log)
    assert len(calls) == 1 and again == first and est2 == est and est2 is not est
    measured_lag(cfg.replace(maxUrange=20.0), log)            # other ranges: other points matched
    assert len(calls) == 2
    st = os.stat(log)
    os.utime(log, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert measured_lag(cfg, log)[1] == est and len(calls) == 3
