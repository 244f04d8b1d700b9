"""Odd lasers mapped correctly: each configuration simulated, mapped with exact odometry, walls recovered."""

import pytest

from rbpf.cli import main
from rbpf.sim import SimConfig, simulate
from helpers import precision_recall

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


def test_changing_beam_counts_and_bad_readings_map_the_walls(tmp_path):
    # every other scan with half the beams (91 over the same 180 deg), in every scan readings that are NaN,
    # inf, zero or negative, and now and then one far above the maximum: the walls come out as with a clean
    # log, and the no-return value is still found
    import numpy as np

    sim = tmp_path / "sim"
    simulate(sim, SimConfig(seed=5, loops=1, odom_noise=False, offset=(0.0123, 0.0317)))
    rng = np.random.default_rng(8)
    out_lines, k, counts, odd = [], 0, set(), 0
    for line in (sim / "sim.clf").read_text().splitlines():
        tok = line.split()
        if tok and tok[0] == "FLASER":
            n = int(tok[1])
            r = tok[2:2 + n]
            if k % 2:
                r = r[::2]
            for j in rng.choice(len(r), size=len(r) // 10, replace=False):
                r[j] = ["nan", "inf", "0.0", "-1.5"][int(rng.integers(4))]
                odd += 1
            if rng.random() < 0.1:     # now and then a stray reading far above the maximum
                r[int(rng.integers(len(r)))] = f"{rng.uniform(100, 1000):.2f}"
                odd += 1
            counts.add(len(r))
            line = " ".join(["FLASER", str(len(r)), *r, *tok[2 + n:]])
            k += 1
        out_lines.append(line)
    (sim / "odd.clf").write_text("\n".join(out_lines) + "\n")
    assert counts == {181, 91} and odd > 1000
    out = tmp_path / "map"
    assert main(["map", str(sim / "odd.clf"), "--out", str(out)]) == 0
    precision, recall = precision_recall(out / "map.yaml", sim)
    assert precision >= 0.95 and recall >= 0.95, (precision, recall)
    from rbpf.logs import range_limits
    max_range, max_urange = range_limits(sim / "odd.clf")
    assert abs(max_range - 81.91) < 1e-3 and max_urange <= 30.0     # the simulator's no-return, its reach
