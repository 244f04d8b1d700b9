"""The refinement (every scan matched against the final map): what it does with each scan, and its report."""

import dataclasses

import numpy as np

from rbpf import refine
from rbpf.config import Config
from rbpf.finalmap import map_along, refine_summary, refine_trajectory
from rbpf.logs import open_log
from rbpf.prepare import sensor_model


def test_refinement_brings_small_errors_back_and_keeps_the_poses_it_cannot_match(sim_exact):
    cfg = Config(maxRange=30.0, maxUrange=30.0)
    scans = list(open_log(sim_exact / "sim.clf"))[:120]
    truth = np.array([s.odom for s in scans])            # exact odometry: the poses the scans were taken at
    grid = map_along(scans, cfg, truth, log_odds=False)
    rng = np.random.default_rng(5)
    starts = truth.copy()
    starts[:80, :2] += rng.uniform(-0.04, 0.04, (80, 2))
    starts[:80, 2] += rng.uniform(-0.02, 0.02, 80)
    starts[80:100, :2] += 100.0                           # outside the map: nothing to match
    scans[100] = dataclasses.replace(scans[100], ranges=np.full_like(scans[100].ranges, 99.0))  # all no-returns
    report = {}
    got = refine_trajectory(grid, scans, starts, cfg, sensor_model(cfg), report=report)
    # the climb's own floor on this map: where it ends when it starts at the truth
    floor = np.hypot(*(refine_trajectory(grid, scans[:80], truth[:80], cfg, sensor_model(cfg))[:, :2]
                       - truth[:80, :2]).T)
    before = np.hypot(*(starts[:80, :2] - truth[:80, :2]).T)
    after = np.hypot(*(got[:80, :2] - truth[:80, :2]).T)
    assert np.median(after) < 0.5 * np.median(before)                # from up to 5.7 cm off ...
    assert np.median(after) < np.median(floor) + 0.005               # ... about as close as from the truth
    assert np.median(np.abs(got[:80, 2] - truth[:80, 2])) < 0.25 * 0.02
    np.testing.assert_array_equal(got[80:101], starts[80:101])    # failed matches and no beams keep their start
    assert report["scans"] == 120 and report["no_beams"] == 1
    assert report["failed"] == 20 and report["beyond_gate"] == 0
    assert report["moved"] == 99 and report["moved_m"][2] < refine.GATE_XY


def test_refine_summary_counts_each_outcome():
    status = np.array([refine.MOVED, refine.MOVED, refine.FAILED, refine.BEYOND_GATE, refine.NO_BEAMS, -1],
                      dtype=np.int8)
    moves = np.array([[0.01, 0.002], [0.03, 0.004], [0.0, 0.0], [0.5, 0.1], [0.0, 0.0], [0.0, 0.0]])
    r = refine_summary(status, moves)
    assert (r["scans"], r["moved"], r["failed"], r["beyond_gate"], r["no_beams"]) == (5, 2, 1, 1, 1)
    assert r["moved_m"][2] == 0.03 and r["turned_rad"][2] == 0.004
    assert r["beyond_gate_largest"] == [0.5, 0.1]


def test_a_climb_beyond_the_gate_keeps_its_start(sim_exact):
    """Starts 3-4 cm off the truth: the default gate lets their climbs back, a 1 cm gate refuses them (each
    keeps its start and is counted beyond the gate) and a 0.01 rad one refuses the turns."""
    cfg = Config(maxRange=30.0, maxUrange=30.0)
    scans = list(open_log(sim_exact / "sim.clf"))[:60]
    truth = np.array([s.odom for s in scans])
    grid = map_along(scans, cfg, truth, log_odds=False)
    rng = np.random.default_rng(11)
    off = rng.uniform(0.03, 0.04, 60) * np.where(rng.random(60) < 0.5, -1.0, 1.0)
    starts = truth.copy()
    starts[:, 0] += off
    wide, tight = {}, {}
    got = refine_trajectory(grid, scans, starts, cfg, sensor_model(cfg), report=wide)
    kept = refine_trajectory(grid, scans, starts, cfg, sensor_model(cfg), report=tight, gate=(0.01, 1.0))
    assert wide["moved"] == 60 and wide["gate"] == [refine.GATE_XY, refine.GATE_THETA]
    assert np.median(np.abs(got[:, 0] - truth[:, 0])) < 0.01
    assert tight["gate"] == [0.01, 1.0] and tight["moved"] + tight["beyond_gate"] == 60
    far = tight["beyond_gate"]
    assert far >= 50 and tight["beyond_gate_largest"][0] >= 0.01
    moved = np.hypot(*(kept[:, :2] - starts[:, :2]).T)
    assert np.sum(moved == 0.0) == far and np.all(moved < 0.01)
    turns = {}
    starts[:, 2] += 0.03
    refine_trajectory(grid, scans, starts, cfg, sensor_model(cfg), report=turns, gate=(1.0, 0.01))
    assert turns["beyond_gate"] >= 50
