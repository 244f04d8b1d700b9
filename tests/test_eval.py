import math

import numpy as np
import pytest

from rbpf.cli import main
from rbpf.accuracy import evaluate


def test_hand_computed_example():
    # trajectory: a square-ish path; the relations disagree in known ways
    stamps = ["1.000000", "2.000000", "3.000000"]
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, math.pi / 2], [1.0, 1.0, math.pi / 2]])
    rel = [
        ("1.000000", "2.000000", 1.0, 0.0, math.pi / 2),        # exact: error 0
        ("2.000000", "3.000000", 1.1, 0.0, 0.0),                # true: 1.1 forward; est 1.0 -> 0.1 m
        ("1.000000", "3.000000", 1.0, 1.0, math.pi / 2 - math.radians(2)),   # 2 deg off
        ("1.000000", "9.000000", 0.0, 0.0, 0.0),                # not in the trajectory
    ]
    r = evaluate(stamps, poses, rel)
    assert r["matched"] == 3 and r["total"] == 4 and r["coverage"] == pytest.approx(0.75)
    # relation 3: est rel (1,1,pi/2); error = inv(rel*) (+) est -> rotation 2 deg and a translation from it
    e3 = _err((1.0, 1.0, math.pi / 2 - math.radians(2)), (1.0, 1.0, math.pi / 2))
    te = np.array([0.0, 0.1, math.hypot(e3[0], e3[1])])
    assert r["trans_mean"] == pytest.approx(te.mean())
    assert r["trans_std"] == pytest.approx(te.std())
    assert r["rot_mean"] == pytest.approx(2.0 / 3)
    assert r["trans2_mean"] == pytest.approx((te ** 2).mean())


def _err(g, e):
    c, s = math.cos(g[2]), math.sin(g[2])
    dx, dy = e[0] - g[0], e[1] - g[1]
    return c * dx + s * dy, -s * dx + c * dy


def test_eval_cli(tmp_path, capsys):
    (tmp_path / "t.txt").write_text("1.000000 0 0 0\n2.000000 1 0 0\n")
    (tmp_path / "r.txt").write_text("1.000000 2.000000 1.0 0 0 0 0 0\n")
    assert main(["eval", str(tmp_path / "t.txt"), str(tmp_path / "r.txt"), "--json"]) == 0
    assert '"trans_mean": 0.0' in capsys.readouterr().out


def test_eval_plot_draws_the_figures_it_prints(tmp_path, capsys):
    """--plot writes a PNG whose title carries the same figures the command prints; --json keeps working."""
    import json

    from rbpf.cli import main
    from rbpf.accuracy import evaluate, read_relations, read_trajectory, relation_errors
    from rbpf.plots import relation_plot
    from rbpf.sim import SimConfig, simulate

    info = simulate(tmp_path / "sim", SimConfig(seed=3, loops=1))
    traj = tmp_path / "odom.txt"
    rel = tmp_path / "sim" / "relations.txt"
    gt = np.loadtxt(tmp_path / "sim" / "ground_truth.txt", dtype=str)
    with open(traj, "w") as f:                 # the ground truth bent a little: errors to draw
        for k, (t, x, y, th) in enumerate(gt):
            f.write(f"{t} {float(x) + 0.001 * k:.6f} {y} {th}\n")
    png = tmp_path / "err.png"
    assert main(["eval", str(traj), str(rel), "--json", "--plot", str(png)]) == 0
    r = json.loads(capsys.readouterr().out)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stamps, poses = read_trajectory(traj)
    relations = read_relations(rel)
    t1, t2, te, re = relation_errors(stamps, poses, relations)
    assert te.size == r["matched"] and abs(te.mean() - r["trans_mean"]) < 1e-12
    assert evaluate(stamps, poses, relations) == r
    title = relation_plot(tmp_path / "again.png", t1, t2, te, re, r)
    assert f"translation {r['trans_mean']:.4f} +- {r['trans_std']:.4f} m" in title
    assert f"rotation {r['rot_mean']:.4f} +- {r['rot_std']:.4f} deg" in title
    assert info["scans"] > 0
