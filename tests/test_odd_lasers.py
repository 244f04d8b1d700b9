"""Odd lasers mapped correctly: each configuration simulated, mapped with exact odometry, walls recovered."""

import pytest

from rbpf.cli import main
from rbpf.sim import SimConfig, simulate
from test_sim_map import precision_recall

CASES = {
    "4000 beams over 360 deg": dict(beams=4000, fov_deg=360.0),
    "360 deg, angles wrap past pi": dict(beams=720, fov_deg=360.0, angle_min_deg=90.0),
    "upside down (negative increment)": dict(beams=181, fov_deg=180.0, angle_min_deg=90.0, increment_sign=-1),
    "off-centre, rotated mount": dict(beams=181, mount=(0.3, -0.15, 0.4)),
    "even beam count, 270 deg": dict(beams=540, fov_deg=270.0),
}


@pytest.mark.parametrize("name", list(CASES))
def test_odd_laser_maps_the_walls(tmp_path, name):
    sim = tmp_path / "sim"
    # walls off the cell grid, as real walls are
    simulate(sim, SimConfig(seed=5, loops=1, odom_noise=False, offset=(0.0123, 0.0317), **CASES[name]))
    out = tmp_path / "map"
    assert main(["map", str(sim / "sim.clf"), "--out", str(out)]) == 0
    precision, recall = precision_recall(out / "map.yaml", sim)
    assert precision >= 0.95 and recall >= 0.95, (name, precision, recall)


def test_4000_beams_are_read_with_their_angles(tmp_path):
    sim = tmp_path / "sim"
    simulate(sim, SimConfig(seed=5, loops=1, odom_noise=False, beams=4000, fov_deg=360.0, scan_hz=1.0))
    from rbpf.logs import open_log

    s = next(iter(open_log(sim / "sim.clf")))
    assert s.n_beams == 4000
    assert abs((s.angles[1] - s.angles[0]) - 2 * 3.141592653589793 / 4000) < 1e-9
