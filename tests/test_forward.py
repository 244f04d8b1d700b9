"""The forward-model MAP map (rbpf.forward): the coordinate-ascent kernel against a brute-force twin, the
objective never falling, the EM fit, and maps of simulated worlds whose thin walls the inverse model blurs."""

import dataclasses
import json

import numpy as np
import pytest

from helpers import cells_with_hits, precision_recall, read_pgm
from rbpf.cli import main
from rbpf import forward as F
from rbpf import forwardmodel as FM
from rbpf.forwardsweep import _flipped
from reference import beam_loglik_ref, forward_map_ref


def _small_case(sim_exact, every_scan=40, every_beam=6):
    """A few scans of the simulated ring with their true poses, their inverse map and their beams."""
    from rbpf.grid import GridSet
    from rbpf.logs import open_log
    from rbpf.maps import dense_map
    from rbpf.mapper import SensorModel, integrate_scan
    from rbpf.outputs import read_trajectory

    stamps, poses = read_trajectory(str(sim_exact / "ground_truth.txt"))
    pose_of = dict(zip(stamps, poses))
    scans, ps = [], []
    for k, s in enumerate(open_log(str(sim_exact / "sim.clf"))):
        if k % every_scan == 0 and s.stamp_str in pose_of:
            scans.append(dataclasses.replace(s, ranges=s.ranges[::every_beam].copy(),
                                             angles=s.angles[::every_beam].copy()))
            ps.append(pose_of[s.stamp_str])
    ps = np.array(ps)
    model = SensorModel(max_range=30.0, max_urange=12.0)
    grids = GridSet(1, 0.05)
    for s, p in zip(scans, ps):
        integrate_scan(grids, np.zeros(1, dtype=np.int64), p[None], s.laser_pose, s.ranges, s.angles, model)
    prob, origin = dense_map(grids, 0)
    return prob, origin, F.collect_rays(scans, ps, 30.0, 12.0)


def test_beam_loglik_matches_its_written_out_twin():
    """A beam's log-likelihood from its first occupied cells, and after a flip of any one of its cells, against
    the written-out model over every occupancy of its five cells."""
    m = F.BeamModel(0.6, 0.2, 0.05, 0.15, 0.04, 0.7, 20.0, 0.8)
    off = np.array([0, 5])
    d = np.array([1.0, 2.98, 3.03, 3.06, 5.0], dtype=np.float32)
    cells = np.arange(5, dtype=np.int32)
    out = np.zeros(F.DEPTH)
    for z, noret in ((3.0, False), (0.5, False), (20.0, True)):
        for pattern in range(32):
            occ = np.array([(pattern >> k) & 1 for k in range(5)], dtype=np.uint8)
            along = [float(d[k]) for k in range(5) if occ[k]][:F.DEPTH]
            row = np.zeros(FM.ROW)
            row[:len(along)] = along
            row[FM.CNT] = len(along)
            got = F._loglik_at(row, len(along), z, noret, m.as_tuple())
            assert got == pytest.approx(beam_loglik_ref(z, noret, along, m.as_tuple()), rel=1e-9, abs=1e-12)
            for k in range(5):
                flipped = occ.copy()
                flipped[k] ^= 1
                n = _flipped(off, cells, d, occ, 0, float(d[k]), int(flipped[k]), row, out)
                want = [float(d[kk]) for kk in range(5) if flipped[kk]][:F.DEPTH]
                if n < 0:
                    assert want == along                    # the flip changed none of the first cells
                else:
                    assert list(out[:n]) == want


@pytest.mark.parametrize("chunk", [F.CHUNK, 5, 100_000])
def test_coordinate_ascent_matches_the_brute_force_twin(sim_exact, chunk, monkeypatch):
    """Sweeps that guess a chunk of cells' changes at once (the default, five cells, every cell of the map)
    end where the cell-by-cell twin does."""
    monkeypatch.setattr(F, "CHUNK", chunk)
    prob, origin, rays = _small_case(sim_exact)
    model = F.BeamModel(0.8, 0.05, 0.05, 0.1, 0.03, 0.5, 12.0, 0.8)
    l0 = -2.0
    fm = F.forward_map(prob, origin, 0.05, rays, 12.0, model=model, l0=l0)
    beams = list(zip(*(a.tolist() for a in rays[:6])))
    occ_ref, total_ref, sweeps_ref = forward_map_ref(prob.tolist(), origin, 0.05, beams, F.BAND,
                                                     (F.BAND + 1) * 0.05, F.DEPTH, model.as_tuple(), l0)
    got = {tuple(c) for c in np.argwhere(fm.occ).tolist()}
    assert len(beams) > 200 and len(occ_ref) > 50 and fm.flips[0] > 10   # the sweeps had work to do
    assert got == occ_ref
    assert fm.objective[-1] == pytest.approx(total_ref, abs=1e-3)    # distances kept as float32
    assert len(fm.flips) == sweeps_ref


def test_the_objective_never_falls_and_is_what_the_map_gives(sim_exact):
    prob, origin, rays = _small_case(sim_exact, every_scan=10, every_beam=2)
    fitted = F.forward_map(prob, origin, 0.05, rays, 12.0)          # the model fitted, as the command does
    fm = F.forward_map(prob, origin, 0.05, rays, 12.0, model=fitted.model, l0=fitted.l0)
    assert len(fm.objective) >= 4 and fm.flips[-1] == 0
    assert np.all(np.diff(fm.objective)[:-1] > 0) and fm.objective[-1] == fm.objective[-2]
    # sweep by sweep, the objective recomputed from scratch on the map each sweep leaves
    scratch = [F.objective_of(F.forward_map(prob, origin, 0.05, rays, 12.0, model=fm.model, l0=fm.l0,
                                            max_sweeps=k).occ, prob, origin, 0.05, rays, 12.0, fm.model, fm.l0)[0]
               for k in range(len(fm.flips) + 1)]
    assert np.all(np.diff(scratch)[:-1] > 0), scratch
    np.testing.assert_allclose(scratch, fm.objective, rtol=1e-6)
    again, ll = F.objective_of(fm.occ, prob, origin, 0.05, rays, 12.0, fm.model, fm.l0)
    assert again == pytest.approx(fm.objective[-1], rel=1e-6)
    assert ll.sum() == pytest.approx(fm.loglik.sum(), rel=1e-6)
    # and the start (the inverse map's occupied cells) is what it was before the sweeps
    start, _ = F.objective_of((np.nan_to_num(prob) > 0.65), prob, origin, 0.05, rays, 12.0, fm.model, fm.l0)
    assert start == pytest.approx(fm.objective[0], rel=1e-6)


def test_em_recovers_a_known_mixture():
    """Beams crossing one, two or three occupied cells 5 cm apart: each returns with probability 0.8 (else
    passes on); hit noise 3 cm, 10 % short readings, 15 % random, 5 % dropouts."""
    rng = np.random.default_rng(3)
    n = 300_000
    depth = rng.integers(1, 4, n)
    d1 = rng.uniform(1.0, 10.0, n)
    dist = np.stack([d1, d1 + 0.05, d1 + 0.10], axis=1)
    dist[np.arange(3)[None, :] >= depth[:, None]] = np.inf
    kind = rng.choice(4, n, p=[0.7, 0.1, 0.05, 0.15])
    k = np.zeros(n, dtype=np.int64)                 # the cell that returns the hit (depth: none, passed all)
    for j in range(3):
        k += (k == j) & (j < depth) & (rng.random(n) > 0.8)
    passed = (kind == 0) & (k >= depth)
    z = np.take_along_axis(np.where(np.isfinite(dist), dist, 0.0), np.minimum(k, 2)[:, None], 1)[:, 0] + \
        rng.normal(0.0, 0.03, n)
    short = kind == 1
    z[short] = np.minimum(rng.exponential(1.0 / 0.8, short.sum()), d1[short] * 0.999)
    z[kind == 3] = rng.uniform(0.0, 12.0, (kind == 3).sum())
    noret = (kind == 2) | passed
    z[noret] = 12.0
    m = F.fit_model(z, noret, dist, depth, 12.0, 0.05, passes=40)
    assert m.sigma == pytest.approx(0.03, rel=0.1)
    assert m.p_ret == pytest.approx(0.8, abs=0.03)
    assert m.w_hit == pytest.approx(0.7, abs=0.03) and m.w_max == pytest.approx(0.05, abs=0.01)
    assert m.w_rand == pytest.approx(0.15, abs=0.03)


@pytest.mark.parametrize("world", [
    dict(seed=10, world="partitions", range_noise=0.03, offset=(0.013, 0.021)),
    dict(seed=12, world="partitions", beams=1441, fov_deg=360.0, offset=(0.007, 0.033)),
])
def test_forward_map_holds_thin_walls_the_inverse_map_blurs(tmp_path, world):
    """Thin slanted walls seen from both sides, walls off the cell grid, 1 % dropouts; a noisy 180-degree
    laser (the inverse map's walls thick) and a dense 360-degree one (grazing rays wear the inverse map's
    walls): the MAP map's walls within one cell of the truth, >= 0.98 both ways, above the inverse map's."""
    from rbpf.sim import SimConfig, simulate

    sim = tmp_path / "sim"
    simulate(sim, SimConfig(loops=1, odom_noise=False, **world))
    figures = {}
    for model in ("inverse", "forward"):
        out = tmp_path / model
        opt = ["--model", "forward"] if model == "forward" else []
        assert main(["map", str(sim / "sim.clf"), "--out", str(out), "--poses", str(sim / "ground_truth.txt"),
                     "--quiet"] + opt) == 0
        figures[model] = precision_recall(out / "map.yaml", sim)
        # map_server's picture: no cell drawn occupied unless a reading ends in it
        dark = read_pgm(out / "map.pgm")[::-1] == 0
        assert dark.any() and not (dark & ~cells_with_hits(out, sim / "sim.clf", sim / "ground_truth.txt")).any()
    (p_inv, r_inv), (p_fwd, r_fwd) = figures["inverse"], figures["forward"]
    assert p_fwd >= 0.98 and r_fwd >= 0.98, figures
    assert min(p_fwd, r_fwd) > min(p_inv, r_inv), figures
    m = json.loads((tmp_path / "forward" / "metrics.json").read_text())["forward_model"]
    assert m["converged"] and m["objective"]["end"] > m["objective"]["start"]
    assert m["forward_map"]["loglik"] > m["inverse_map"]["loglik"]
    rows = (tmp_path / "forward" / "residuals.txt").read_text().splitlines()
    assert rows[0].startswith("#") and len(rows) - 1 == json.loads(
        (tmp_path / "forward" / "metrics.json").read_text())["scans_integrated"]
    assert (tmp_path / "forward" / "residuals.png").stat().st_size > 10_000


def test_bad_map_model_is_one_line(tmp_path, capsys):
    assert main(["run", "--out", str(tmp_path / "m"), "--mapModel", "backward"]) != 0
    err = capsys.readouterr().err
    assert "mapModel" in err and "'forward'" in err and "Traceback" not in err


def test_run_with_the_forward_map_refines_against_it(sim_drift, tmp_path):
    """``rbpf run --mapModel forward``: the final map is the forward model's (binary), every update's scan
    has its residual, and the trajectory refined against that map is as good as against the inverse map."""
    import rbpf

    errs = {}
    for model in ("inverse", "forward"):
        out = tmp_path / model
        res = rbpf.run(str(sim_drift / "sim.clf"), out=str(out), particles=8, mapModel=model, progress=False)
        errs[model] = rbpf.evaluate(res, str(sim_drift / "relations.txt"))["trans_mean"]
    m = json.loads((tmp_path / "forward" / "metrics.json").read_text())
    f = m["forward_model"]
    assert json.loads((tmp_path / "inverse" / "metrics.json").read_text())["forward_model"] is None
    assert f["forward_map"]["loglik"] > f["inverse_map"]["loglik"] and f["converged"]
    prob = np.load(tmp_path / "forward" / "map.npy")
    assert set(np.unique(prob[np.isfinite(prob)]).tolist()) == {0.0, 1.0}
    rows = (tmp_path / "forward" / "residuals.txt").read_text().splitlines()[1:]
    assert len(rows) == m["updates"]
    # the map is the updates' scans at the filter's poses: each of its walls holds one of their readings
    hits = cells_with_hits(tmp_path / "forward", sim_drift / "sim.clf", tmp_path / "forward" / "trajectory.online.txt",
                           {r.split()[0] for r in rows})
    assert (prob == 1.0).any() and not ((prob == 1.0) & ~hits).any()
    assert errs["forward"] <= 1.1 * errs["inverse"] + 0.002, errs
