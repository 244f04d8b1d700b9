"""rbpf compare: the odometry and filter maps on one canvas, with figures, checked for content."""

import json

import numpy as np
import pytest

from rbpf.cli import main
from rbpf.compare import COLOURS, canvas_of, find_relations, overlay, place
from rbpf.outputs import read_map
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
        assert "map_quality" not in m          # figures of the map alone rank a smeared map well: not given


def test_picture_is_a_figure_whose_titles_are_the_json_figures(compared):
    """compare.png: a figure at most 1600 px wide, one panel per estimate titled with its figures as
    compare.json has them, and the overlay; every panel shares the limits, which hold every map's evidence."""
    out, r = compared
    png = (out / "compare.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and 800 <= int.from_bytes(png[16:20], "big") <= 1600
    c = r["canvas"]
    names = list(r["maps"])
    assert names == ["odometry", "filter", "scan matching"] and c["panels"] == names + ["overlay"]
    for name, title in zip(names, c["titles"]):
        m = r["maps"][name]
        assert title == m["title"] and title.startswith(name)
        assert f"{m['eval']['trans_mean']:.4f} m" in title and f"{m['eval']['matched']} relations" in title
        assert f"{100 * m['endpoint_agreement']:.1f} % of end points on walls" in title
    x0, x1, y0, y1 = c["limits"]
    for name in names:
        prob, o, res = read_map(out / name.replace(" ", "_") / "map.yaml")
        ys, xs = np.nonzero(np.isfinite(prob))
        assert x0 <= o[0] + xs.min() * res and o[0] + (xs.max() + 1) * res <= x1
        assert y0 <= o[1] + ys.min() * res and o[1] + (ys.max() + 1) * res <= y1


def test_overlay_colours_each_maps_walls():
    """The overlay panel's image: a wall only one map has in that map's colour, walls of several darker mixes,
    the rest white; the maps placed on one canvas by their origins."""
    res = 0.1
    a = np.full((10, 10), np.nan, dtype=np.float32)
    a[2, 3] = 0.9
    a[5, 5] = 0.9
    b = np.full((10, 10), 0.1, dtype=np.float32)
    b[5 - 2, 5 - 1] = 0.9             # b's origin is (0.1, 0.2): its cell (3, 4) is a's (5, 5)
    origin, shape = canvas_of([(a, (0.0, 0.0)), (b, (0.1, 0.2))], res)
    assert np.allclose(origin, (0.0, 0.0)) and shape == (12, 11)
    pa, pb = place(a, (0.0, 0.0), origin, shape, res), place(b, (0.1, 0.2), origin, shape, res)
    ov = overlay([pa, pb], ["odometry", "filter"])
    assert tuple(ov[2, 3]) == COLOURS["odometry"]
    both = np.array(COLOURS["odometry"], dtype=float) / 2 + np.array(COLOURS["filter"]) / 2
    assert np.allclose(ov[5, 5], np.clip(both * 0.65, 0, 255).astype(np.uint8))
    rest = np.ones(shape, dtype=bool)
    rest[2, 3] = rest[5, 5] = False
    assert (ov[rest] == 255).all()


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
