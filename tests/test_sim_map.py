import numpy as np

from rbpf.cli import main
from rbpf.outputs import read_map
from helpers import precision_recall, read_pgm, wall_cells


def test_exact_odometry_map_recovers_the_walls(sim_exact, tmp_path):
    out = tmp_path / "map"
    assert main(["map", str(sim_exact / "sim.clf"), "--out", str(out)]) == 0
    precision, recall = precision_recall(out / "map.yaml", sim_exact)
    assert precision >= 0.95 and recall >= 0.95, (precision, recall)
    for f in ("map.pgm", "map.yaml", "map.png", "map.npy", "config.toml", "metrics.json"):
        assert (out / f).exists()
    head = (out / "map.pgm").read_bytes()[:2]
    assert head == b"P5"
    _check_trinary(out)


def _check_trinary(out):
    """map.pgm is map_server's trinary image of map.npy: 0 occupied, 254 free, 205 no evidence either way
    (never seen, at the prior, or in between); map.yaml says so."""
    img = read_pgm(out / "map.pgm")[::-1]      # row 0 = lowest y, as map.npy
    prob = np.load(out / "map.npy")
    assert img.shape == prob.shape
    assert set(np.unique(img).tolist()) <= {0, 205, 254}
    with np.errstate(invalid="ignore"):
        assert np.array_equal(img == 0, prob > 0.65)
        assert np.array_equal(img == 254, prob < 0.196)
    assert np.all(img[np.isnan(prob) | (prob == 0.5)] == 205)
    assert (img == 0).any() and (img == 254).any()
    assert "mode: trinary" in (out / "map.yaml").read_text()
    # cut to the cells drawn occupied or free and a margin of CROP_MARGIN cells
    from rbpf.outputs import CROP_MARGIN

    with np.errstate(invalid="ignore"):
        ev = (prob > 0.65) | (prob < 0.196)
    rows, cols = np.nonzero(ev.any(axis=1))[0], np.nonzero(ev.any(axis=0))[0]
    assert rows[0] <= CROP_MARGIN and prob.shape[0] - 1 - rows[-1] <= CROP_MARGIN
    assert cols[0] <= CROP_MARGIN and prob.shape[1] - 1 - cols[-1] <= CROP_MARGIN


def test_drifting_odometry_map_does_not(sim_drift, tmp_path):
    # the same check must fail on a map made from drifting odometry: the test can tell a bad map
    out = tmp_path / "map"
    assert main(["map", str(sim_drift / "sim.clf"), "--out", str(out)]) == 0
    precision, recall = precision_recall(out / "map.yaml", sim_drift)
    assert precision < 0.9


def test_map_from_trajectory_file(sim_drift, tmp_path):
    out = tmp_path / "map"
    assert main(["map", str(sim_drift / "sim.clf"), "--out", str(out), "--poses",
                 str(sim_drift / "ground_truth.txt")]) == 0
    precision, recall = precision_recall(out / "map.yaml", sim_drift)
    assert precision >= 0.95 and recall >= 0.95, (precision, recall)


def test_ground_truth_map_holds_the_walls(sim_exact):
    prob, origin, res = read_map(sim_exact / "ground_truth_map.yaml")
    gt = wall_cells(np.loadtxt(sim_exact / "walls.txt"), origin, res, prob.shape)
    np.testing.assert_array_equal(prob > 0.5, gt)


def test_logger_with_no_return_codes_beside_its_stated_maximum(tmp_path):
    """A ROBOTLASER1 logger whose max_range field (81.9) lies between its two no-return codes (81.83, 81.91),
    12 % of readings no-returns, real readings under 30 m: the codes are no-returns (not walls 80 m out), the
    rays are cut near the real readings' reach, and the map holds the walls."""
    import json

    from rbpf.logs import range_choice
    from rbpf.sim import SimConfig, simulate

    sim = tmp_path / "sim"
    simulate(sim, SimConfig(seed=11, loops=1, robotlaser=True, range_field=81.9, no_return_codes=(81.83, 81.91),
                            dropout=0.12, odom_noise=False))
    max_range, max_urange, why = range_choice(sim / "sim.clf")
    assert abs(max_range - 81.83) < 1e-3 and max_urange <= 30.0, why
    out = tmp_path / "map"
    assert main(["map", str(sim / "sim.clf"), "--out", str(out), "--poses", str(sim / "ground_truth.txt")]) == 0
    precision, recall = precision_recall(out / "map.yaml", sim)
    assert precision >= 0.95 and recall >= 0.95, (precision, recall)
    m = json.loads((out / "metrics.json").read_text())
    assert m["ranges"]["maxUrange"] == max_urange and "no-return code" in m["ranges"]["why"]
    assert m["map"]["width"] * 0.05 < 2 * 24 + 2 * max_urange
