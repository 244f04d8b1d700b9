"""The Rerun adapter: a recording read back has the entities of the design with the right content."""

import json
import math

import numpy as np
import pytest

from rbpf.cli import main
from rbpf.logs import open_log
from rbpf.outputs import map_image, read_map
from rbpf.paths import PathTree
from rbpf.viz import common_ancestor_age, downsample_max, split_nodes
from rrd import decode_png, read_rrd, timelines

N, TOP, EVERY, PX = 10, 3, 5, 96


@pytest.fixture(scope="module")
def recorded(sim_drift, tmp_path_factory):
    out = tmp_path_factory.mktemp("viz")
    rrd = out / "run.rrd"
    args = ["run", str(sim_drift / "sim.clf"), "--particles", str(N), "--linearUpdate", "0.5",
            "--angularUpdate", "0.5", "--seed", "2"]
    assert main(args + ["--out", str(out / "with"), "--rrd", str(rrd), "--viz-top-k", str(TOP),
                        "--viz-map-every", str(EVERY), "--viz-map-px", str(PX)]) == 0
    assert main(args + ["--out", str(out / "without")]) == 0
    metrics = json.loads((out / "with" / "metrics.json").read_text())
    return out, read_rrd(rrd), metrics, rrd


def test_viewer_does_not_change_the_run(recorded):
    out = recorded[0]
    assert (out / "with" / "trajectory.txt").read_text() == (out / "without" / "trajectory.txt").read_text()


def test_timelines_are_the_logs(recorded, sim_drift):
    out, ents, m, rrd = recorded
    assert timelines(rrd) == {"scan", "time"}          # Rerun's own log_time is off
    rows = ents["/world/particles"]
    assert len(rows) == m["updates"]
    scans = [r["scan"] for r in rows]
    assert scans == sorted(set(scans))
    stamps = [s.stamp for s in open_log(sim_drift / "sim.clf")]
    for r in rows:
        assert abs(r["time"].timestamp() - stamps[r["scan"]]) < 1e-5


def test_one_pose_per_particle_sized_by_weight(recorded):
    _, ents, m, _ = recorded
    for r, w in zip(ents["/world/particles"], ents["/stats/weights"]):
        assert len(r["Points2D:positions"]) == N
        tensor = w["BarChart:values"][0]
        weights = np.array(tensor["buffer"])
        assert tensor["shape"] == [N] and abs(weights.sum() - 1) < 1e-9
        # radius grows with weight
        radii = np.array(r["Points2D:radii"])
        order = np.argsort(weights)
        assert (np.diff(radii[order]) >= -1e-6).all()


def test_map_image_size_placement_and_pixels(recorded):
    out, ents, _, _ = recorded
    prob, origin, res = read_map(out / "with" / "map.yaml")
    last = ents["/world/map"][-1]          # the final map, re-integrated along the best path
    assert last["EncodedImage:media_type"] == ["image/png"]
    img = decode_png(bytes(last["EncodedImage:blob"][0]))
    factor = math.ceil(max(prob.shape) / PX)
    assert img.shape == (math.ceil(prob.shape[0] / factor), math.ceil(prob.shape[1] / factor))
    np.testing.assert_allclose(last["Transform3D:translation"][0], [origin[0], origin[1], 0], atol=1e-5)
    np.testing.assert_allclose(last["Transform3D:scale"][0], [res * factor, res * factor, 1], rtol=1e-6)
    # pixel row 0 is the lowest y; each pixel is the max over its block of cells
    ref = map_image(downsample_max(prob, factor))[::-1]
    assert np.array_equal(img, ref)
    assert ents["/world"][0]["Transform3D:scale"] == [[1.0, -1.0, 1.0]]


def test_maps_logged_at_the_interval(recorded):
    _, ents, m, _ = recorded
    expect = len(range(1, m["updates"] + 1, EVERY))
    assert len(ents["/world/map"]) == expect + 1          # + the final map
    for r in range(TOP):
        assert len(ents[f"/particles/{r}/map"]) == expect
        assert len(ents[f"/particles/{r}/path"]) == expect
    assert f"/particles/{TOP}/map" not in ents


def test_top_k_ranked_by_weight(recorded):
    _, ents, _, _ = recorded
    for rows in zip(*(ents[f"/particles/{r}/info"] for r in range(TOP))):
        w = [float(row["TextDocument:text"][0].split("weight ")[1].split(",")[0]) for row in rows]
        assert w == sorted(w, reverse=True)
        assert len({row["scan"] for row in rows}) == 1


def test_stats(recorded):
    _, ents, m, _ = recorded
    neff = [r["Scalars:scalars"][0] for r in ents["/stats/neff"]]
    assert len(neff) == m["updates"] and all(1 - 1e-9 <= v <= N + 1e-9 for v in neff)
    assert sum(not r["static"] for r in ents["/stats/resampled"]) == m["resamplings"]
    anc = [r["Scalars:scalars"][0] for r in ents["/stats/ancestors"]]
    assert all(1 <= a <= N for a in anc)
    assert len(ents["/stats/scan_match_score"]) == m["updates"]
    best = ents["/world/best/path"][-1]["LineStrips2D:strips"][0]
    assert len(best) == m["updates"]
    assert len(ents["/world/scan"]) == m["updates"]


def test_blueprint_is_saved(recorded):
    import rerun.chunk as rc

    assert rc.RrdReader(str(recorded[3])).blueprints()


def test_downsample_max_against_loops():
    rng = np.random.default_rng(1)
    p = rng.random((23, 17)).astype(np.float32)
    p[rng.random(p.shape) < 0.3] = np.nan
    f = 4
    out = downsample_max(p, f)
    assert out.shape == (6, 5)
    for i in range(6):
        for j in range(5):
            block = p[i * f:(i + 1) * f, j * f:(j + 1) * f]
            v = block[np.isfinite(block)]
            if v.size:
                assert out[i, j] == v.max()
            else:
                assert np.isnan(out[i, j])


def test_ancestry_split_points():
    t = PathTree()
    root = t.extend(np.array([-1]), np.zeros((1, 3)), 0)               # node 0
    g1 = t.extend(np.array([0, 0, 0]), np.ones((3, 3)), 1)             # 1, 2, 3
    g2 = t.extend(np.array([1, 1, 3]), np.full((3, 3), 2.0), 2)        # 4, 5, 6
    assert list(split_nodes(t, g2, 4)) == [4, 1, 0]
    assert common_ancestor_age(t, g2) == 2
    assert common_ancestor_age(t, g2[:2]) == 1
    assert common_ancestor_age(t, g2[:1]) == 0
    assert root[0] == 0 and list(g1) == [1, 2, 3]


def test_thumbnail_against_dense_map(sim_drift):
    """The viewer's map picture, straight from the tiles, equals the dense map max-pooled by hand."""
    from rbpf.grid import GridSet
    from rbpf.maps import thumbnail
    from rbpf.mapper import SensorModel, integrate_scan
    from rbpf.grid import LO
    from scanmatch.tiles import HITS, VISITS

    grids = GridSet(1, 0.05)
    which = np.zeros(1, dtype=np.int64)
    for k, s in enumerate(open_log(sim_drift / "sim.clf")):
        if k % 7 == 0:
            integrate_scan(grids, which, s.odom[None], s.laser_pose, s.ranges, s.angles, SensorModel(max_range=30, max_urange=30))
        if k > 400:
            break
    i0, j0, i1, j1 = grids.extent_cells(0)
    for model in ("logodds", "counting"):
        for px in (40, 97, 10000):
            img, origin, scale = thumbnail(grids, 0, px, model)
            f = max(1, math.ceil(max(i1 - i0, j1 - j0) / px))
            assert scale == pytest.approx(0.05 * f) and origin == pytest.approx((i0 * 0.05, j0 * 0.05))
            vis = grids.window(0, i0, j0, i1 - i0, j1 - j0, VISITS).astype(np.float64)
            if model == "counting":
                p = grids.window(0, i0, j0, i1 - i0, j1 - j0, HITS) / np.where(vis > 0, vis, 1)
            else:
                lo = grids.window(0, i0, j0, i1 - i0, j1 - j0, LO).astype(np.float64)
                p = 1 - 1 / (1 + np.exp(lo))
            p[vis <= 0] = np.nan
            ref = np.full(img.shape, 205, dtype=np.uint8)
            for a in range(img.shape[0]):
                for b in range(img.shape[1]):
                    block = p[a * f:(a + 1) * f, b * f:(b + 1) * f]
                    block = block[np.isfinite(block)]
                    if block.size:
                        ref[a, b] = min(254, max(0, np.rint(255 * (1 - block.max()))))
            assert np.array_equal(img, ref), (model, px)


def test_in_run_maps_are_placed_at_the_tile_extent(recorded):
    _, ents, _, _ = recorded
    for row in ents["/world/map"][:-1] + ents["/particles/0/map"]:
        img = decode_png(bytes(row["EncodedImage:blob"][0]))
        s = row["Transform3D:scale"][0][0]
        assert max(img.shape) <= PX
        t = row["Transform3D:translation"][0]
        # the origin sits on a tile corner (32 cells of 5 cm)
        assert abs(t[0] / 1.6 - round(t[0] / 1.6)) < 1e-4 and abs(t[1] / 1.6 - round(t[1] / 1.6)) < 1e-4
        assert s >= 0.05 - 1e-9
