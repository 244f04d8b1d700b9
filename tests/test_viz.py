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
    assert stamps[0] < 1e6                              # the simulator's clock is not Unix time:
    t0 = stamps[rows[0]["scan"]]                         # seconds from the first update
    for r in rows:
        assert abs(r["time"].total_seconds() - (stamps[r["scan"]] - t0)) < 1e-5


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
    last = ents["/world/final_map"][-1]          # the final map, re-integrated along the best path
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
    images = [r for r in ents["/world/map"] if "EncodedImage:blob" in r]
    assert len(images) == expect and len(ents["/world/map"]) == expect + 1      # + the clear at the end
    assert len(ents["/world/final_map"]) == 1
    for r in range(TOP):
        assert len(ents[f"/particles/{r}/map"]) == expect
        assert len(ents[f"/particles/{r}/path"]) == expect
        assert len(ents[f"/particles/{r}/pose"]) == expect
    assert f"/particles/{TOP}/map" not in ents


def test_map_pictures_keep_one_size_and_cover_the_map(recorded):
    """The viewer takes one image size per entity: every picture PX square, the metres per pixel doubled when
    the map outgrows it; each picture covers its particle's map."""
    _, ents, _, _ = recorded
    for path in ["/world/map"] + [f"/particles/{r}/map" for r in range(TOP)]:
        rows = [r for r in ents[path] if "EncodedImage:blob" in r]
        scales = []
        for row in rows:
            img = decode_png(bytes(row["EncodedImage:blob"][0]))
            assert img.shape == (PX, PX)
            s = row["Transform3D:scale"][0][0]
            scales.append(s)
            assert (img < 205).any()                    # walls seen, in the picture
        ratios = np.array(scales[1:]) / np.array(scales[:-1])
        assert np.all(np.isclose(ratios, 1.0) | np.isclose(ratios, np.round(ratios)) & (ratios >= 2))


def test_top_k_ranked_by_weight(recorded):
    _, ents, _, _ = recorded
    for rows in zip(*(ents[f"/particles/{r}/info"] for r in range(TOP))):
        w = [float(row["TextDocument:text"][0].split("weight ")[1].split(",")[0]) for row in rows]
        assert w == sorted(w, reverse=True)
        assert len({row["scan"] for row in rows}) == 1


def test_stats(recorded):
    _, ents, m, _ = recorded
    neff = [r["Scalars:scalars"][0] for r in ents["/stats/neff"] if not r["static"]]
    assert len(neff) == m["updates"] and all(1 - 1e-9 <= v <= N + 1e-9 for v in neff)
    assert sum(not r["static"] for r in ents["/stats/resampled"]) == m["resamplings"]
    anc = [r["Scalars:scalars"][0] for r in ents["/stats/ancestors"] if not r["static"]]
    assert all(1 <= a <= N for a in anc)
    assert sum(not r["static"] for r in ents["/stats/scan_match_score"]) == m["updates"]
    best = ents["/world/best/path"][-1]["LineStrips2D:strips"][0]
    assert len(best) == m["updates"]
    assert len(ents["/world/scan"]) == m["updates"]
    assert ents["/world/scan"][0]["Points2D:radii"][0] < 0          # screen points: seen at any zoom
    age = [r["Scalars:scalars"][0] for r in ents["/stats/common_ancestor_age"] if not r["static"]]
    assert all(a >= 1 for a in age) and max(age) > 1
    names = {p: ents[p][0]["SeriesLines:names"][0] for p in ("/stats/neff", "/stats/ancestors",
                                                               "/stats/common_ancestor_age")}
    colours = {p: ents[p][0]["SeriesLines:colors"][0] for p in names}
    assert len(set(names.values())) == 3 and len(set(colours.values())) == 3


def test_best_path_ends_at_the_best_pose_every_update(recorded):
    _, ents, m, _ = recorded
    paths = [r for r in ents["/world/best/path"]]
    poses = ents["/world/best/pose"]
    assert len(paths) == m["updates"] + 1 and len(poses) == m["updates"]      # + the final one
    for path, pose in zip(paths, poses):
        assert path["scan"] == pose["scan"]
        np.testing.assert_allclose(path["LineStrips2D:strips"][0][-1], pose["Points2D:positions"][0], atol=1e-5)
    # the best pose drawn above the particles, the scan and the path
    assert poses[0]["Points2D:draw_order"][0] > ents["/world/particles"][0]["Points2D:draw_order"][0]
    assert len(ents["/world/odometry/path"]) == m["updates"] + 1


def test_rank_views_name_their_particle_and_weight(recorded):
    _, ents, _, _ = recorded
    for r in range(TOP):
        for pose, title, info in zip(ents[f"/particles/{r}/pose"], ents[f"/particles/{r}/title"],
                                     ents[f"/particles/{r}/info"]):
            assert pose["scan"] == title["scan"] == info["scan"]
            label, pose = title["Points2D:labels"][0], title
            pic = next(m for m in ents[f"/particles/{r}/map"] if m["scan"] == title["scan"])
            (x0, y0, _), side = pic["Transform3D:translation"][0], pic["Transform3D:scale"][0][0] * PX
            x, y = title["Points2D:positions"][0]
            assert x0 < x < x0 + side and y0 + 0.5 * side < y < y0 + side       # inside, near the top
            i = int(info["TextDocument:text"][0].split("particle ")[1].split(",")[0])
            w = float(info["TextDocument:text"][0].split("weight ")[1].split(",")[0])
            assert label.startswith(f"particle {i}, weight ") and pose["Points2D:show_labels"][0]
            assert abs(float(label.split("weight ")[1]) - w) <= 6e-4          # 3 decimals against 4


def test_blueprint_is_saved(recorded):
    import rerun.chunk as rc

    assert rc.RrdReader(str(recorded[3])).blueprints()


@pytest.mark.parametrize("view", [False, True])
def test_downsample_max_against_loops(view):
    rng = np.random.default_rng(1)
    p = rng.random((25, 20)).astype(np.float32)
    p[rng.random(p.shape) < 0.3] = np.nan
    p = p[2:, 3:] if view else p[:23, :17].copy()   # a cropped map is a view, not contiguous
    p[4:8, 4:8] = np.nan                         # a block never observed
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
    # two roots (each particle's first update its own node): the start pose is their common ancestor
    r2 = t.extend(np.array([-1, -1]), np.zeros((2, 3)), 0)
    c2 = t.extend(r2, np.ones((2, 3)), 1)
    assert common_ancestor_age(t, c2) == 2 and common_ancestor_age(t, r2) == 1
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
        # a fixed canvas (as the viewer gets): 30 x 30 pixels of 3 x 3 cells from a corner off the map
        ci, cj, size, f = i0 - 7, j0 - 4, 30, 3
        img, origin, scale = thumbnail(grids, 0, 30, model, canvas=(ci, cj, size, f))
        assert img.shape == (30, 30) and scale == pytest.approx(0.15)
        assert origin == pytest.approx((ci * 0.05, cj * 0.05))
        vis = grids.window(0, ci, cj, size * f, size * f, VISITS).astype(np.float64)
        if model == "counting":
            p = grids.window(0, ci, cj, size * f, size * f, HITS) / np.where(vis > 0, vis, 1)
        else:
            p = 1 - 1 / (1 + np.exp(grids.window(0, ci, cj, size * f, size * f, LO).astype(np.float64)))
        p[vis <= 0] = np.nan
        for a in range(size):
            for b in range(size):
                block = p[a * f:(a + 1) * f, b * f:(b + 1) * f]
                block = block[np.isfinite(block)]
                want = min(254, max(0, np.rint(255 * (1 - block.max())))) if block.size else 205
                assert img[a, b] == want, (model, a, b)


def test_in_run_maps_are_placed_on_cell_corners(recorded):
    _, ents, _, _ = recorded
    for row in [r for r in ents["/world/map"] if "EncodedImage:blob" in r] + ents["/particles/0/map"]:
        s = row["Transform3D:scale"][0][0]
        t = row["Transform3D:translation"][0]
        assert abs(t[0] / 0.05 - round(t[0] / 0.05)) < 1e-3 and abs(t[1] / 0.05 - round(t[1] / 0.05)) < 1e-3
        assert s >= 0.05 - 1e-9 and abs(s / 0.05 - round(s / 0.05)) < 1e-6
