"""kiss-icp odometry: planar scans in, poses out; on simulated logs with known ground truth."""

import math

import numpy as np
import pytest

from rbpf.cli import main
from rbpf.config import Config
from rbpf.accuracy import evaluate_files
from rbpf.prepare import effective_config

from conftest import without_odometry

pytest.importorskip("kiss_icp")


@pytest.fixture(scope="module")
def no_odom(sim_drift, tmp_path_factory):
    d = tmp_path_factory.mktemp("noodom")
    without_odometry(sim_drift / "sim.clf", d / "noodom.clf")
    assert main(["map", str(sim_drift / "sim.clf"), "--out", str(d / "wheel")]) == 0
    wheel = evaluate_files(d / "wheel" / "trajectory.txt", sim_drift / "relations.txt")
    return d, wheel


def test_kiss_icp_without_odometry_beats_drifting_odometry(sim_drift, no_odom):
    d, wheel = no_odom
    assert main(["odometry", str(d / "noodom.clf"), "--out", str(d / "kiss")]) == 0
    kiss = evaluate_files(d / "kiss" / "trajectory.txt", sim_drift / "relations.txt")
    assert kiss["matched"] == wheel["matched"] > 0
    assert kiss["trans_mean"] < wheel["trans_mean"] / 5
    assert kiss["rot_mean"] < wheel["rot_mean"] / 3


def test_fused_beats_both_inputs_alone(sim_drift, no_odom):
    d, wheel = no_odom
    assert main(["odometry", str(sim_drift / "sim.clf"), "--out", str(d / "fused"), "--odometry", "fused"]) == 0
    fused = evaluate_files(d / "fused" / "trajectory.txt", sim_drift / "relations.txt")
    assert fused["trans_mean"] < wheel["trans_mean"] / 5


def test_filter_fed_with_kiss_icp_maps_the_loop(sim_drift, no_odom):
    d, wheel = no_odom
    assert main(["run", str(d / "noodom.clf"), "--out", str(d / "run"), "--odometry", "kiss-icp",
                 "--particles", "10", "--linearUpdate", "0.5", "--angularUpdate", "0.5"]) == 0
    est = evaluate_files(d / "run" / "trajectory.txt", sim_drift / "relations.txt")
    assert est["trans_mean"] < wheel["trans_mean"] / 5
    cfg = (d / "run" / "config.toml").read_text()
    assert 'odometry = "kiss-icp"' in cfg and "srr = 0.05" in cfg   # the narrower kiss-icp motion noise


def _room():
    wall1 = np.stack([np.linspace(-4, 6, 200), np.full(200, 3.0)], 1)
    wall2 = np.stack([np.full(150, 6.0), np.linspace(-3, 3, 150)], 1)
    box = np.stack([np.linspace(1, 2, 30), np.full(30, -1.5)], 1)
    return np.concatenate([wall1, wall2, box])


def _seen_from(world, x, y, t):
    c, s = math.cos(t), math.sin(t)
    return (world - [x, y]) @ np.array([[c, -s], [s, c]])      # world -> robot frame


def test_registration_recovers_a_motion_within_a_voxel():
    from scanmatch.kiss import KissOdometry

    rng = np.random.default_rng(0)
    world = _room()
    k = KissOdometry(max_range=20, voxel_size=0.1, fixed_threshold=0.3)
    for x, y, t in [(0.0, 0.0, 0.0), (0.03, 0.01, 0.005), (0.06, 0.02, 0.01)]:
        est = k.register(_seen_from(world, x, y, t) + rng.normal(0, 0.002, (world.shape[0], 2)))
    np.testing.assert_allclose(est, [0.06, 0.02, 0.01], atol=0.005)


def test_registration_needs_a_guess_beyond_a_voxel():
    """kiss-icp finds correspondences in the neighbouring voxels only: a 3-voxel jump is missed without a
    guess, and recovered from a wheel guess that is within a voxel."""
    from scanmatch.kiss import KissOdometry

    world = _room()
    alone = KissOdometry(max_range=20, voxel_size=0.05, fixed_threshold=0.15)
    alone.register(_seen_from(world, 0, 0, 0))
    far = alone.register(_seen_from(world, 0.15, 0.0, 0.0))
    assert abs(far[0] - 0.15) > 0.05
    seeded = KissOdometry(max_range=20, voxel_size=0.05, fixed_threshold=0.15)
    seeded.register(_seen_from(world, 0, 0, 0))
    est = seeded.register(_seen_from(world, 0.15, 0.0, 0.0), guess=(0.13, 0.01, 0.0))
    np.testing.assert_allclose(est, [0.15, 0.0, 0.0], atol=0.005)


def test_motion_noise_follows_the_odometry_source():
    wheel = Config(maxRange=30, maxUrange=20)
    assert effective_config(wheel, "unused").srr == 0.1
    kiss = effective_config(Config(odometry="kiss-icp", maxRange=30, maxUrange=20), "unused")
    assert (kiss.srr, kiss.srt, kiss.str, kiss.stt) == (0.05, 0.1, 0.05, 0.1)
    fused = effective_config(Config(odometry="fused", maxRange=30, maxUrange=20), "unused")
    assert (fused.srr, fused.srt, fused.str, fused.stt) == (0.1, 0.2, 0.1, 0.2)   # the wheels' noise
    own = effective_config(Config(odometry="kiss-icp", srr=0.05, maxRange=30, maxUrange=20), "unused")
    assert own.srr == 0.05 and own.stt == 0.2                   # the user's own noise is kept
