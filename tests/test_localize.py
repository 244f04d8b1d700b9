"""rbpf localize: Monte Carlo localization on a fixed map_server map."""

import numpy as np
import pytest

from rbpf.accuracy import evaluate_files
from rbpf.cli import main
from rbpf.errors import InputError
from rbpf.mapfile import grid_from_map, read_map_file
from rbpf.outputs import read_trajectory


def _first_truth(sim):
    return ",".join((sim / "ground_truth.txt").read_text().split()[1:4])


def test_localizes_a_drifting_log_on_a_map_another_tool_made(sim_drift, tmp_path, capsys):
    """The simulator's ground-truth map (a plain map_server PGM + YAML, no rbpf state) and the drifting
    log, given its first pose: every scan localized to centimetres, where the odometry is off by metres."""
    out = tmp_path / "loc"
    assert main(["localize", str(sim_drift / "sim.clf"), "--map", str(sim_drift / "ground_truth_map.yaml"),
                 "--out", str(out), "--initialPose", _first_truth(sim_drift), "--particles", "15"]) == 0
    assert "converged at update" in capsys.readouterr().out
    est = evaluate_files(out / "trajectory.txt", sim_drift / "relations.txt")
    assert main(["map", str(sim_drift / "sim.clf"), "--out", str(tmp_path / "odo"), "-q"]) == 0
    odo = evaluate_files(tmp_path / "odo" / "trajectory.txt", sim_drift / "relations.txt")
    assert est["matched"] == odo["matched"] > 0
    assert est["trans_mean"] < 0.04 and est["trans_mean"] < odo["trans_mean"] / 10
    assert est["rot_mean"] < 0.5
    stamps, poses = read_trajectory(out / "trajectory.txt")
    truth = np.loadtxt(sim_drift / "ground_truth.txt")
    assert len(stamps) == truth.shape[0]
    assert np.median(np.hypot(*(poses[:, :2] - truth[:, 1:3]).T)) < 0.05      # in the map's own frame
    import json

    m = json.loads((out / "metrics.json").read_text())
    assert m["warning"] is None and m["converged"]["update"] is not None and m["endpoint_agreement"] > 0.9
    assert m["scans"] == len(stamps) and 0 < m["updates"] < m["scans"]


def test_a_map_of_another_building_is_reported(sim_drift, tmp_path, capsys):
    from rbpf.sim import SimConfig, simulate

    simulate(tmp_path / "hall", SimConfig(seed=5, loops=1, world="hall"))
    assert main(["localize", str(sim_drift / "sim.clf"), "--map", str(tmp_path / "hall" / "ground_truth_map.yaml"),
                 "--out", str(tmp_path / "loc"), "--initialPose", _first_truth(sim_drift), "--particles", "5"]) == 3
    err = capsys.readouterr().err
    assert "do not match" in err and "Traceback" not in err


def _write_map(d, pixels, yaml_extra="", magic="P5", comment=True):
    h, w = pixels.shape
    head = f"{magic}\n" + ("# made by hand\n" if comment else "") + f"{w} {h}\n255\n"
    if magic == "P5":
        (d / "m.pgm").write_bytes(head.encode() + pixels.astype(np.uint8).tobytes())
    else:
        (d / "m.pgm").write_text(head + "\n".join(" ".join(str(v) for v in row) for row in pixels) + "\n")
    (d / "m.yaml").write_text(f"image: m.pgm\nresolution: 0.1\norigin: [1.0, -2.0, 0.0]\n{yaml_extra}")
    return d / "m.yaml"


@pytest.mark.parametrize("magic", ["P5", "P2"])
def test_map_server_maps_read_by_their_convention(tmp_path, magic):
    """Pixel v means occupancy (255 - v) / 255 (negate 0; v / 255 with negate 1); trinary: occupied above
    occupied_thresh, free below free_thresh, unknown between; the image's top row is the highest y."""
    px = np.array([[0, 254, 205], [100, 250, 10]])            # top row first
    prob, origin, res = read_map_file(_write_map(tmp_path, px, magic=magic))
    assert origin == (1.0, -2.0) and res == 0.1
    # row 0 = lowest y = the image's last row; 100 -> 0.61 and 205 -> 0.196 are neither occupied nor free
    want = np.array([[np.nan, 0.0, 1.0], [1.0, 0.0, np.nan]], dtype=np.float32)
    np.testing.assert_array_equal(prob, want)
    neg, _, _ = read_map_file(_write_map(tmp_path, px, "negate: 1\n", magic=magic))
    np.testing.assert_array_equal(neg, np.array([[np.nan, 1.0, 0.0], [0.0, 1.0, 1.0]], dtype=np.float32))
    scale, _, _ = read_map_file(_write_map(tmp_path, px, "mode: scale\n", magic=magic))
    np.testing.assert_allclose(scale, (255.0 - np.array([[100, 250, 10], [0, 254, np.nan]])) / 255.0, rtol=1e-6)


def test_bad_map_files_name_the_field(tmp_path):
    _write_map(tmp_path, np.zeros((2, 2)))
    (tmp_path / "bad.yaml").write_text("image: m.pgm\nresolution: 0.1\norigin: [1.0, 2.0]\n")
    with pytest.raises(InputError, match=r"bad.yaml:3: field 'origin'"):
        read_map_file(tmp_path / "bad.yaml")
    (tmp_path / "bad.yaml").write_text("image: m.pgm\nresolution: fine\norigin: [0, 0, 0]\n")
    with pytest.raises(InputError, match=r"bad.yaml:2: field 'resolution': not a number"):
        read_map_file(tmp_path / "bad.yaml")
    (tmp_path / "bad.yaml").write_text("image: none.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    with pytest.raises(InputError, match="none.pgm: cannot open the map image"):
        read_map_file(tmp_path / "bad.yaml")
    (tmp_path / "m.pgm").write_bytes(b"P5\n4 4\n255\n" + bytes(3))
    with pytest.raises(InputError, match="3 bytes of pixels, 16 expected"):
        read_map_file(tmp_path / "m.yaml")


def test_grid_from_map_holds_the_cells_and_their_centres(tmp_path):
    """The matcher's grid of a map: an occupied cell is a hit with its mean hit point at the map cell's
    centre, even where the map's origin is off rbpf's cell lattice; a free cell a visit; unknown nothing."""
    from scanmatch.tiles import HITS, MX, MY, QSCALE, VISITS

    rng = np.random.default_rng(0)
    prob = rng.choice(np.array([0.0, 1.0, np.nan], dtype=np.float32), size=(40, 70), p=[0.6, 0.2, 0.2])
    res = 0.05
    origin = (-1.0 + 0.3 * res, 2.0 + 0.6 * res)               # off the lattice by 0.3 / 0.6 of a cell
    g = grid_from_map(prob, origin, res, occ_thr=0.1)
    for r in range(0, 40, 7):
        for c in range(0, 70, 9):
            x, y = origin[0] + (c + 0.5) * res, origin[1] + (r + 0.5) * res
            i, j = int(np.floor(x / res)), int(np.floor(y / res))
            cell = {ch: g.window(0, i, j, 1, 1, ch)[0, 0] for ch in (HITS, VISITS, MX, MY)}
            if np.isnan(prob[r, c]):
                assert cell[VISITS] == 0
            elif prob[r, c] == 0.0:
                assert cell[VISITS] == 1 and cell[HITS] == 0
            else:
                assert cell[VISITS] == 1 and cell[HITS] == 1
                assert abs((i + cell[MX] / QSCALE) * res - x) <= res / QSCALE
                assert abs((j + cell[MY] / QSCALE) * res - y) <= res / QSCALE


def test_the_fixed_map_is_shared_and_never_written(sim_drift):
    """A filter on a fixed map: every particle reads the one map's tiles, and updates leave them as they were."""
    from rbpf.config import Config
    from rbpf.filter import ParticleFilter
    from rbpf.logs import open_log
    from rbpf.mapper import SensorModel

    prob, origin, res = read_map_file(sim_drift / "ground_truth_map.yaml")
    g = grid_from_map(prob, origin, res, occ_thr=0.1)
    before, tiles = g.pool.copy(), g.tiles_in_use
    cfg = Config(particles=4, delta=res)
    pf = ParticleFilter(cfg, SensorModel(max_range=81.9, max_urange=22.0), np.random.default_rng(0), fixed_map=g)
    assert g.n_maps == 4 and (g.tables == g.tables[0]).all()
    for k, scan in enumerate(open_log(sim_drift / "sim.clf")):
        if k % 10 == 0:
            pf.update(scan, k)
        if k > 60:
            break
    assert pf.updates == 7 and g.tiles_in_use == tiles and np.array_equal(g.pool, before)


def test_global_localization_finds_the_start_and_says_where_it_converged(sim_drift, tmp_path):
    """--global, no initial pose: the first scan's best places anywhere in the map, the particles round them
    converge as the robot moves, and every scan (those before the convergence too, through the winning
    particle's ancestry) lands where the ground truth has it."""
    import json

    out = tmp_path / "g"
    assert main(["localize", str(sim_drift / "sim.clf"), "--map", str(sim_drift / "ground_truth_map.yaml"),
                 "--out", str(out), "--global", "-q"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["global"]["places"] > 1 and m["global"]["first_converged"]["scan"] < m["scans"] // 4
    assert m["particle_counts"]["first"] == 200 and m["particle_counts"]["last"] == 30 and m["warning"] is None
    _, poses = read_trajectory(out / "trajectory.txt")
    truth = np.loadtxt(sim_drift / "ground_truth.txt")
    err = np.hypot(*(poses[:, :2] - truth[:, 1:3]).T)
    assert np.percentile(err, 95) < 0.1


def test_global_localization_on_another_building_reports_it(sim_drift, tmp_path, capsys):
    from rbpf.sim import SimConfig, simulate

    simulate(tmp_path / "hall", SimConfig(seed=5, loops=1, world="hall"))
    assert main(["localize", str(sim_drift / "sim.clf"), "--map", str(tmp_path / "hall" / "ground_truth_map.yaml"),
                 "--out", str(tmp_path / "loc"), "--global", "--particles", "5"]) == 3
    assert "did not converge" in capsys.readouterr().err
    import json

    m = json.loads((tmp_path / "loc" / "metrics.json").read_text())
    assert m["converged"]["update"] is None and m["global"]["first_converged"] is None


def test_top_poses_best_is_the_exhaustive_best():
    """The global search's first place is the best of every pose of its window (each angle step, each cell),
    scored one by one; every place's score is its pose's score; the places are apart."""
    from scanmatch.correlative import build_pyramid, geometry, score_at
    from scanmatch.globalsearch import top_poses

    rng = np.random.default_rng(1)
    # an L-shaped room and a pillar, points every 5 cm
    t = np.arange(0, 4, 0.05)
    walls = np.r_[np.c_[t, 0 * t], np.c_[0 * t, t], np.c_[t[:40], 0 * t[:40] + 2.0], np.c_[0 * t[:20] + 3, t[:20] + 1]]
    pyr = build_pyramid(walls, 0.1, 0.15, 4)
    truth = np.array([1.3, 0.9, 0.4])
    c, s = np.cos(truth[2]), np.sin(truth[2])
    local = (walls[rng.choice(len(walls), 60, replace=False)] - truth[:2]) @ np.array([[c, -s], [s, c]])
    pts = np.ascontiguousarray(local.T)
    guess = np.array([2.0, 1.5, 0.0])
    window = np.array([12, 8, 0.05, 3])
    poses, scores = top_poses(pyr.levels, geometry(pyr), pts, guess, window, 0.05, 5, 5, 3)
    # every pose of the window, scored on the same cells as the search's (the points' cells at the guess,
    # shifted by whole cells)
    from scanmatch.correlative import _block_score, _point_cells

    best, arg = -1.0, None
    for a in range(-8, 9):
        th = guess[2] + a * 0.05
        ci, cj = np.empty(60, dtype=np.int64), np.empty(60, dtype=np.int64)
        _point_cells(pts[0], pts[1], np.cos(th), np.sin(th), guess[0], guess[1], *geometry(pyr), ci, cj)
        for di in range(-12, 13):
            for dj in range(-12, 13):
                v = _block_score(pyr.levels[0], 1, ci, cj, di, dj)
                if v > best:
                    best, arg = v, (guess[0] + dj * 0.1, guess[1] + di * 0.1, th)
    assert scores[0] == pytest.approx(best) and np.allclose(poses[0], arg)
    assert np.hypot(*(poses[0, :2] - truth[:2])) < 0.15
    for p, v in zip(poses, scores):      # (score_at places the points anew: within a cell's rounding)
        assert abs(v - score_at(pyr.levels[0], geometry(pyr), pts, *p)) < 0.1
    assert (np.diff(scores) <= 0).all()
    for i in range(len(poses)):
        for j in range(i):
            apart = np.abs(poses[i] - poses[j]) > np.array([0.5, 0.5, 0.15]) - 1e-9
            assert apart.any()


def test_kld_count():
    """Fox 2003: n = (k - 1) / (2 eps) (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z)^3 for k occupied bins;
    a cluster tighter than a bin is one bin wherever it lies (the bins are centred on it)."""
    from rbpf.localize import KLD_EPSILON, KLD_Z, kld_count

    rng = np.random.default_rng(0)
    tight = np.c_[rng.normal(0.25, 0.02, (50, 2)), rng.normal(3.14, 0.01, 50)]   # across x = 0.25, theta = pi
    assert kld_count(tight, 10, 500) == 10
    two = np.r_[tight, tight + [5.0, 0.0, 0.0]]
    a = 2.0 / 9.0
    want = int(np.ceil(1 / (2 * KLD_EPSILON) * (1 - a + np.sqrt(a) * KLD_Z) ** 3))
    assert kld_count(two, 10, 500) == want and kld_count(two, 10, 40) == 40


def test_localization_recording_shows_the_map_particles_and_scan(sim_drift, tmp_path):
    """--rrd: the map, the particles (200 at the global start, the KLD count at the end), the scan and the best
    path, on the scan timeline; no per-particle maps (they all share the one map)."""
    from rrd import read_rrd

    rrd = tmp_path / "loc.rrd"
    assert main(["localize", str(sim_drift / "sim.clf"), "--map", str(sim_drift / "ground_truth_map.yaml"),
                 "--out", str(tmp_path / "loc"), "--global", "-q", "--rrd", str(rrd)]) == 0
    ents = read_rrd(rrd)
    for name in ("/world/map", "/world/particles", "/world/scan", "/world/best/path", "/stats/neff"):
        assert name in ents
    assert not any(e.startswith("/particles/") for e in ents)
    rows = ents["/world/particles"]
    assert np.asarray(rows[0]["Points2D:positions"]).shape == (200, 2)
    assert np.asarray(rows[-1]["Points2D:positions"]).shape == (30, 2) and rows[-1]["scan"] > rows[0]["scan"]


def test_localizes_a_ros2_bag_as_its_carmen_log(sim_drift, tmp_path):
    """The same log as a ROS 2 bag (written by rbpf convert): localized as well as the CARMEN log."""
    pytest.importorskip("rosbags")
    bag = tmp_path / "bag"
    assert main(["convert", str(sim_drift / "sim.clf"), "--to", "bag2", "--out", str(bag), "-q"]) == 0
    assert main(["localize", str(bag), "--map", str(sim_drift / "ground_truth_map.yaml"), "--out",
                 str(tmp_path / "loc"), "--initialPose", _first_truth(sim_drift), "-q"]) == 0
    est = evaluate_files(tmp_path / "loc" / "trajectory.txt", sim_drift / "relations.txt")
    assert est["matched"] > 0 and est["trans_mean"] < 0.04
