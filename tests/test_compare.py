"""rbpf compare: the odometry and filter maps on one canvas, with figures, checked for content."""

import json

import numpy as np
import pytest

from rbpf.cli import main
from rbpf.compare import COLOURS, canvas_of, draw_path, find_relations, grey, place
from rbpf.outputs import read_map, read_trajectory
from rrd import decode_png, read_rrd


@pytest.fixture(scope="module")
def compared(sim_drift, tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    assert main(["compare", str(sim_drift / "sim.clf"), "--out", str(out), "--relations",
                 str(sim_drift / "relations.txt"), "--particles", "15", "--rrd", str(out / "c.rrd")]) == 0
    return out, json.loads((out / "compare.json").read_text())


def test_figures(compared):
    _, r = compared
    odo, flt, sm = r["maps"]["odometry"], r["maps"]["filter"], r["maps"]["scan matching"]
    assert sm["eval"]["trans_mean"] < odo["eval"]["trans_mean"]
    assert odo["eval"]["matched"] == flt["eval"]["matched"] > 0
    assert flt["eval"]["trans_mean"] < odo["eval"]["trans_mean"] / 3
    # a consistent map: the scans' end points land on its walls far more often
    assert flt["endpoint_agreement"] > odo["endpoint_agreement"] + 0.2
    assert 0 < odo["endpoint_agreement"] < flt["endpoint_agreement"] <= 1
    for m in (odo, flt, sm):
        assert 0 < m["map_quality"]["mean_entropy_bits"] < 1 and m["map_quality"]["observed_cells"] > 1000


def test_picture_panels_are_the_maps_aligned(compared):
    out, r = compared
    img = decode_png((out / "compare.png").read_bytes())
    c = r["canvas"]
    w, h, gap = c["panel_width"], c["panel_height"], c["gap"]
    names = list(r["maps"])
    assert names == ["odometry", "filter", "scan matching"] and c["panels"] == names + ["overlay"]
    n = len(c["panels"])
    assert img.shape == (h, n * w + (n - 1) * gap, 3)
    maps = [read_map(out / name.replace(" ", "_") / "map.yaml") for name in names]
    origin, shape = canvas_of([(p, o) for p, o, _ in maps], maps[0][2])
    assert shape == (h, w) and np.allclose(origin, c["origin"])
    for i, (name, (prob, o, res)) in enumerate(zip(names, maps)):
        panel = img[:, i * (w + gap): i * (w + gap) + w]
        ref = grey(place(prob, o, origin, shape, res))[::-1]
        path = (panel == COLOURS[name]).all(axis=2)
        assert path.sum() > 100                          # the trajectory is drawn
        assert np.array_equal(panel[~path], ref[~path])  # everything else is the map, in place
    ov = img[:, (n - 1) * (w + gap):]
    occ = [np.nan_to_num(place(p, o, origin, shape, res), nan=0)[::-1] > 0.65 for p, o, res in maps]
    filt = occ[1]
    odo = occ[0] | occ[2]
    only = filt & ~odo
    mark = np.zeros(shape + (3,), dtype=np.uint8)
    width = max(1, int(round(0.15 / c["resolution"])))
    for name in names:
        stamps, poses = read_trajectory(out / name.replace(" ", "_") / "trajectory.txt")
        draw_path(mark, poses, origin, c["resolution"], (1, 1, 1), width)
    on_path = mark[::-1, :, 0] == 1
    sel = only & ~on_path
    assert sel.sum() > 100
    assert (ov[sel] == COLOURS["filter"]).all()
    assert (ov[~filt & ~odo & ~on_path] == 255).all()


def test_recording_has_the_pair(compared):
    out, _ = compared
    ents = read_rrd(out / "c.rrd")
    for name in ("odometry", "filter", "scan_matching"):
        prob, origin, res = read_map(out / name / "map.yaml")
        row = ents[f"/{name}/map"][0]
        assert row["static"]
        assert decode_png(bytes(row["EncodedImage:blob"][0])).shape == prob.shape
        np.testing.assert_allclose(row["Transform3D:translation"][0][:2], origin, atol=1e-5)
        assert f"/{name}/path" in ents


def test_endpoint_agreement_by_hand(tmp_path):
    from rbpf.compare import endpoint_agreement
    from rbpf.config import Config

    # one scan of three beams from the origin, facing +x: end points at (1, 0), (0, 1) (beam at +90 deg) and
    # (-2, 0) (beam at 180 deg); the map has a wall cell under the first only
    log = tmp_path / "one.clf"
    log.write_text("ROBOTLASER1 0 0 3.141592653589793 1.5707963267948966 80 0.01 0 3 1.0 1.0 2.0 0 "
                   "0 0 0 0 0 0 0 0 0 0 0 5.0 h 5.0\n")
    prob = np.zeros((100, 100), dtype=np.float32)
    origin = (-2.5, -2.5)
    prob[int(2.5 / 0.05), int(3.5 / 0.05)] = 0.9          # the cell holding (1, 0)
    cfg = Config(maxRange=80.0, maxUrange=80.0)
    assert endpoint_agreement(str(log), ["5.0"], np.zeros((1, 3)), prob, origin, 0.05, cfg) == pytest.approx(1 / 3)


def test_relations_found_beside_the_log(tmp_path):
    (tmp_path / "intel.clf").write_text("")
    assert find_relations(str(tmp_path / "intel.clf")) is None
    (tmp_path / "intel.relations").write_text("")
    assert find_relations(str(tmp_path / "intel.clf")) == str(tmp_path / "intel.relations")
    (tmp_path / "s.clf.gz").write_text("")
    (tmp_path / "s.relations").write_text("")
    assert find_relations(str(tmp_path / "s.clf.gz")) == str(tmp_path / "s.relations")
