"""Loop closure while the filter runs: the online closer following a growing path whose tail changes, on the
simulator's drifting log (ground truth known)."""

import numpy as np
import pytest

from rbpf.logs import open_log
from rbpf.onlineloops import APPLY_XY, OnlineCloser
from rbpf.poses import compose, relative


def _updates(sim, every=0.5, bias=0.001):
    """(scan indices, drifting poses, true poses, scans) of the log's scans every ``every`` m of odometry; the
    drifting poses are the truth's increments with ``bias`` rad of turn added per metre (a path a filter
    might hold before the loop closes: metres off after a loop, where the log's own odometry is off by more
    than any window searches)."""
    scans = list(open_log(str(sim / "sim.clf")))
    truth = np.loadtxt(sim / "ground_truth.txt")[:, 1:4]
    keep, last = [0], scans[0].odom
    for k, s in enumerate(scans):
        if np.hypot(*(s.odom[:2] - last[:2])) >= every:
            keep.append(k)
            last = s.odom
    idx = np.array(keep)
    true = truth[idx]
    raw = [true[0]]
    for k in range(1, idx.size):
        z = relative(true[k - 1], true[k])
        z[2] += bias * np.hypot(z[0], z[1])
        raw.append(compose(raw[-1], z))
    return idx, np.array(raw), true, scans


@pytest.fixture(scope="module")
def two_loops(tmp_path_factory):
    """The simulator's log of two loops (the back end's test log: its loops close)."""
    from rbpf.sim import SimConfig, simulate

    d = tmp_path_factory.mktemp("two_loops")
    simulate(d, SimConfig(seed=7, loops=2))
    return d


def test_the_closer_closes_the_loop_as_the_path_grows(two_loops):
    """Fed the drifting odometry a few updates at a time, with the newest updates now and then replaced by
    other poses (the best particle changing), the closer ends where the truth is, much nearer than the
    odometry, and asks the filter to take its path when a closure moves the newest pose."""
    idx, raw, true, scans = _updates(two_loops)
    c = OnlineCloser(30.0, 30.0)
    rng = np.random.default_rng(0)
    path = raw.copy()
    applied = 0
    n = 4
    while n <= len(idx):
        shown = path[:n].copy()
        if n > 8 and rng.random() < 0.3:       # a tail that the next call replaces
            shown[-3:] += rng.normal(0, 0.02, (3, 3))
        fixed = c.step(idx[:n], shown, scans)
        if fixed is not None:
            applied += 1
            # the filter's path from now on: the corrected poses, then the odometry's increments from there
            tail = np.array([compose(fixed[-1], relative(raw[n - 1], r)) for r in raw[n:]])
            path = np.vstack([fixed, tail]) if len(tail) else fixed
        n += 4
    assert applied >= 1 and c.applied == applied and len(c.closures) >= 2
    err_odom = np.hypot(*(raw[:, :2] - true[:, :2]).T)
    err = np.hypot(*(c.graph.poses[:, :2] - true[:c.n, :2]).T)
    assert err_odom.max() > 4 * APPLY_XY
    assert np.percentile(err, 95) < 0.25 * np.percentile(err_odom, 95)


def test_truncation_keeps_the_graph_a_fresh_build_would_have(two_loops):
    """A tail replaced: what depended on the old tail goes (closures, queries); the chain's edges keep what
    the filter measured before the cut and take the new tail's increments after it, as a closer fed the new
    path at once has them."""
    idx, raw, _, scans = _updates(two_loops)
    n = len(idx)
    a = OnlineCloser(30.0, 30.0)
    a.step(idx, raw, scans)
    assert a.closures
    other = a.raw.copy()                  # the path the filter holds now (the graph's, where it took it)
    m = n - 25
    other[m:] += 0.05
    assert a._common(idx, other) == m
    before = np.array([z for z, _ in a.seq])
    a._truncate(m)
    assert a.n == m and a.graph.poses.shape[0] == m and len(a.points) == m
    assert all(q < m and c < m for q, c, _, _ in a.closures) and all(q < m for q in a.queries)
    a._append(idx[m:], other[m:], scans)
    b = OnlineCloser(30.0, 30.0)
    b._append(idx, other, scans)
    assert a.n == b.n == n
    seq = np.array([z for z, _ in a.seq])
    assert np.array_equal(seq[:m - 1], before[:m - 1])
    assert np.allclose(seq[m - 1:], np.array([z for z, _ in b.seq])[m - 1:], atol=1e-12)
    ij, z, _ = a.graph.edges()
    assert ij.shape[0] == n - 1 + len(a.closures)
    loops = {e for _, _, e, _ in a.closures}
    chain = np.array([k for k in range(ij.shape[0]) if k not in loops])
    assert (ij[chain, 1] - ij[chain, 0] == 1).all() and np.array_equal(np.sort(ij[chain, 0]), np.arange(n - 1))
    assert np.array_equal(z[chain][np.argsort(ij[chain, 0])], seq)


def test_filter_takes_the_corrected_path_where_its_particles_lose_the_loop(tmp_path):
    """Three particles on three loops with strong rotational drift: the particles cannot hold the loop, the
    closer corrects them while filtering, and the filter's own path is better for it (the back end's
    result is no worse)."""
    import json

    from rbpf.accuracy import evaluate_files
    from rbpf.cli import main
    from rbpf.sim import SimConfig, simulate

    simulate(tmp_path / "sim", SimConfig(seed=7, loops=3, rot_bias=0.04, trans_scale=1.06))
    rel = tmp_path / "sim" / "relations.txt"
    err = {}
    for on in ("online", "end"):
        out = tmp_path / on
        assert main(["run", str(tmp_path / "sim" / "sim.clf"), "--out", str(out), "--particles", "3", "--seed", "1",
                     "-q", "--loopClosure", on]) == 0
        m = json.loads((out / "metrics.json").read_text())
        err[on] = (evaluate_files(out / "trajectory.online.txt", rel)["trans_mean"],
                   evaluate_files(out / "trajectory.txt", rel)["trans_mean"], m["loop_closure_online"])
    assert err["online"][2]["applied"] >= 1 and err["end"][2] is None
    assert err["online"][0] < 0.75 * err["end"][0], err
    assert err["online"][1] <= 1.05 * err["end"][1], err
