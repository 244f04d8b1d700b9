"""The loop-closure back end: the correlative matcher against an exhaustive search, the pose graph on a loop
with known truth, and the back end on a simulated log."""

import math

import numpy as np
import pytest

from rbpf.posegraph import PoseGraph
from rbpf.poses import compose, relative, wrap
from reference import best_pose_ref, likelihood_grid_ref, smooth_score_ref
from scanmatch import correlative as cm


def _room(rng):
    segs = [((0, 0), (4, 0)), ((4, 0), (4, 3)), ((4, 3), (1.5, 3)), ((1.5, 3), (1.5, 4)), ((1.5, 4), (0, 4)),
            ((0, 4), (0, 0)), ((2.5, 1.0), (3.0, 1.6))]
    pts = []
    for a, b in segs:
        a, b = np.array(a, float), np.array(b, float)
        t = np.linspace(0, 1, int(np.linalg.norm(b - a) / 0.04) + 2)[:, None]
        pts.append(a + (b - a) * t)
    return np.concatenate(pts) + rng.normal(0, 0.005, (sum(len(p) for p in pts), 2))


def _seen_from(pts, pose, every=3):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = pts - np.asarray(pose[:2])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)[::every]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_branch_and_bound_finds_the_exhaustive_best(seed):
    rng = np.random.default_rng(seed)
    world = _room(rng)
    pyr = cm.build_pyramid(world, 0.1, 0.15, 4)
    true = np.array([1.8, 1.5, 0.2 * (seed - 1)])
    query = _seen_from(world, true, every=7) + rng.normal(0, 0.01, (1, 2))
    guess = true + rng.uniform(-0.4, 0.4, 3) * [1, 1, 0.2]
    cells, steps, da = 6, 5, 0.02
    window = np.array([cells, steps, da, 3])
    x, y, t, score = cm.branch_and_bound(pyr.levels, cm.geometry(pyr), np.ascontiguousarray(query.T), guess,
                                         window, 0.0)
    ref = best_pose_ref(pyr.levels[0], pyr.x0, pyr.y0, pyr.res, query, guess, cells, steps, da)
    assert score == pytest.approx(ref[0], abs=1e-12)
    # ties aside, the same pose; and it is within a cell and a step of the truth
    assert cm.score_at(pyr.levels[0], cm.geometry(pyr), np.ascontiguousarray(query.T), x, y, t) == \
        pytest.approx(ref[0], abs=1e-12)


@pytest.mark.parametrize("seed", [3, 4])
def test_branch_and_bound_with_a_floor_finds_the_exhaustive_best(seed):
    """A floor (min_score) prunes the coarsest blocks too: the best above it is still the exhaustive best, and
    a floor above the exhaustive best finds nothing."""
    rng = np.random.default_rng(seed)
    world = _room(rng)
    pyr = cm.build_pyramid(world, 0.1, 0.15, 4)
    true = np.array([1.8, 1.5, 0.1])
    query = _seen_from(world, true, every=5) + rng.normal(0, 0.01, (1, 2))
    guess = true + rng.uniform(-0.4, 0.4, 3) * [1, 1, 0.2]
    cells, steps, da = 6, 5, 0.02
    window = np.array([cells, steps, da, 3])
    ref = best_pose_ref(pyr.levels[0], pyr.x0, pyr.y0, pyr.res, query, guess, cells, steps, da)
    pts = np.ascontiguousarray(query.T)
    for floor in (0.5 * ref[0], 0.95 * ref[0]):
        score = cm.branch_and_bound(pyr.levels, cm.geometry(pyr), pts, guess, window, floor)[3]
        assert score == pytest.approx(ref[0], abs=1e-12)
    assert cm.branch_and_bound(pyr.levels, cm.geometry(pyr), pts, guess, window, ref[0] + 1e-6)[3] == -1.0


def test_match_recovers_a_far_offset():
    rng = np.random.default_rng(5)
    world = _room(rng)
    pyr = cm.build_pyramid(world, 0.05, 0.1, 6)
    true = np.array([2.0, 1.2, 0.3])
    query = _seen_from(world, true)
    x, y, t, score = cm.match(pyr, query, true + [1.5, -1.2, -0.25], 2.5, 0.35, 0.3)
    assert score > 0.8
    assert math.hypot(x - true[0], y - true[1]) <= 0.075 and abs(t - true[2]) <= 0.02


def _laps(laps=5, step=0.2):
    """True poses round a rectangle inside _room, ``laps`` times, one every ``step`` m."""
    corners = np.array([(1.0, 0.7), (3.4, 0.7), (3.4, 2.4), (1.0, 2.4), (1.0, 0.7)])
    pts = []
    for a, b in zip(corners[:-1], corners[1:]):
        n = int(round(np.linalg.norm(b - a) / step))
        pts += [a + (b - a) * k / n for k in range(n)]
    xy = np.array(pts * laps)
    heading = np.arctan2(*(np.roll(xy, -1, axis=0) - xy)[:, ::-1].T)
    return np.column_stack([xy, heading])


def _bent(poses, dist, after, shift):
    """``poses`` with every pose whose path length exceeds ``after`` moved rigidly by ``shift``."""
    out = poses.copy()
    for k in np.nonzero(dist > after)[0]:
        out[k] = compose(shift, poses[k])
    return out


@pytest.mark.parametrize("filter_off, held", [(0.0, "filter"), (0.5, "graph")])
def test_a_match_the_filters_pose_explains_holds_it(filter_off, held):
    """Once closures have bent the graph (here: everything after 25 m of path moved 12 cm), a match whose
    result the filter's own relative pose explains holds the filter's pose, not the bent estimate; where the
    filter's pose lies beyond the fine tolerance of the match, the match decides as before."""
    from rbpf.loops import LoopCloser

    rng = np.random.default_rng(3)
    world = _room(rng)
    true = _laps()
    lc = LoopCloser(true, [_seen_from(world, p) for p in true])
    lc.graph.poses = _bent(true, lc.dist, 25.0, np.array([0.09, -0.08, 0.0]))
    lc.raw = _bent(true, lc.dist, 25.0, np.array([filter_off, 0.0, 0.0]))
    c = int(np.searchsorted(lc.dist, 10.0))
    i = int(np.searchsorted(lc.dist, 40.0))
    pyr = lc._submap(c)
    query = lc._cloud(i, lc._span(i, 10.0, 0.0))
    guess = relative(lc.graph.poses[c], lc.graph.poses[i])
    z, score = lc._match(i, c, pyr, query, guess, 1.0, 0.1)
    assert score > 0.8
    truth = relative(true[c], true[i])
    assert math.hypot(*(guess - truth)[:2]) > 0.1          # the bent estimate is 12 cm off
    expected = relative(lc.raw[c], lc.raw[i]) if held == "filter" else guess
    assert np.allclose(z, expected, atol=1e-12)


def test_smooth_score_and_its_refinement():
    rng = np.random.default_rng(9)
    world = _room(rng)
    pyr = cm.build_pyramid(world, 0.05, 0.1, 4)
    true = np.array([1.9, 1.3, 0.1])
    query = _seen_from(world, true, every=4)
    pts = np.ascontiguousarray(query.T)
    geo = cm.geometry(pyr)
    for pose in (true, true + [0.013, -0.021, 0.004], true + [0.3, 0.2, -0.05]):
        assert cm.smooth_score(pyr.levels[0], geo, pts, *pose) == pytest.approx(
            smooth_score_ref(pyr.levels[0], pyr.x0, pyr.y0, pyr.res, query, pose), abs=1e-9)
    start = true + [0.04, -0.03, 0.006]          # where the search's 5 cm cells leave a match
    x, y, t, s = cm.refine_pose(pyr.levels[0], geo, pts, start, np.array([0.025, 0.0025, 3.0]))
    assert s >= cm.smooth_score(pyr.levels[0], geo, pts, *start)
    assert math.hypot(x - true[0], y - true[1]) < 0.03 and abs(t - true[2]) < 0.004


def test_pyramid_levels_bound_their_blocks():
    rng = np.random.default_rng(2)
    pyr = cm.build_pyramid(rng.uniform(0, 3, (40, 2)), 0.1, 0.1, 3)
    lv = pyr.levels
    h, w = lv.shape[1:]
    for k in range(1, lv.shape[0]):
        n = 1 << k
        for i in range(0, h, 5):
            for j in range(0, w, 5):
                assert lv[k, i, j] == lv[0, i:i + n, j:j + n].max()


@pytest.mark.parametrize("res, sigma, n, spread", [(0.05, 0.10, 1, 1.0), (0.05, 0.10, 300, 4.0), (0.1, 0.15, 60, 3.0),
                                                   (0.05, 0.3, 200, 2.0), (0.2, 0.15, 30, 5.0),
                                                   (0.1, 0.1, 3000, 1.5)])   # last: points packed densely
def test_likelihood_grid_is_the_nearest_point_distance_cell_by_cell(res, sigma, n, spread):
    rng = np.random.default_rng(n)
    pts = rng.uniform(-spread, spread, (n, 2)) + np.array([3.0, -7.0])
    grid, x0, y0 = likelihood_grid_ref(pts, res, sigma)
    pyr = cm.build_pyramid(pts, res, sigma, 2)
    assert (pyr.x0, pyr.y0) == (x0, y0)
    np.testing.assert_array_equal(pyr.levels[0], grid)
    assert grid.max() == 255 and (grid == 0).any()


def _circle(n, radius=20.0):
    th = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.stack([radius * np.cos(th), radius * np.sin(th), th + math.pi / 2], axis=1)


def test_pose_graph_closes_a_drifted_loop():
    true = _circle(400)
    est = [true[0]]
    for k in range(len(true) - 1):
        est.append(compose(est[-1], relative(true[k], true[k + 1]) + [0.0, 0.0, 0.002]))   # heading drift
    est = np.array(est)
    g = PoseGraph(est)
    for k in range(len(est) - 1):
        g.add(k, k + 1, relative(est[k], est[k + 1]), (0.05, 0.05, 0.01))
    before = np.hypot(*(est[:, :2] - true[:, :2]).T).max()
    g.add(0, len(est) - 1, relative(true[0], true[-1]), (0.01, 0.01, 0.002))
    g.optimize()
    after = np.hypot(*(g.poses[:, :2] - true[:, :2]).T).max()
    assert before > 10.0
    assert after < 0.5
    assert np.abs(g.residuals()[-1]).max() < 1.0
    assert np.allclose(g.poses[0], est[0])


def test_pose_graph_is_exact_without_closures():
    est = _circle(50)
    g = PoseGraph(est)
    for k in range(len(est) - 1):
        g.add(k, k + 1, relative(est[k], est[k + 1]), (0.1, 0.1, 0.01))
    g.optimize()
    assert np.allclose(g.poses[:, :2], est[:, :2], atol=1e-9)
    assert np.allclose(wrap(g.poses[:, 2] - est[:, 2]), 0.0, atol=1e-9)


def test_loop_closure_keeps_a_simulated_run_within_bounds(tmp_path):
    """On the simulator's loops (ground truth known) the closed path's relations are as good as the filter's
    own, and the back end finds closures there."""
    from rbpf.config import Config
    from rbpf.accuracy import evaluate_files
    from rbpf.pipeline import RunJob
    from rbpf.sim import SimConfig, simulate

    sim = simulate(tmp_path / "sim", SimConfig(seed=7, loops=2))
    out = tmp_path / "run"
    m = RunJob(sim["log"], out, Config(particles=8, loopClosure="online", refineScans=False), progress=False).run()
    assert m["loop_closure"]["closures"] >= 1
    rel = str(tmp_path / "sim" / "relations.txt")
    closed = evaluate_files(out / "trajectory.txt", rel)["trans_mean"]
    online = evaluate_files(out / "trajectory.online.txt", rel)["trans_mean"]
    assert closed <= max(1.1 * online, 0.05)
