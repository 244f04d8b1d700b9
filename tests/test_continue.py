"""rbpf run --continue: a log cut in two, the first part run, the second continuing it, against one run of
the whole log."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from rbpf.accuracy import evaluate_files
from rbpf.cli import main
from rbpf.outputs import read_trajectory

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "split_log.py"


def _split(log, at, d):
    spec = importlib.util.spec_from_file_location("split_log", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    d.mkdir(exist_ok=True)
    mod.split(str(log), at, str(d / "first.clf"), str(d / "second.clf"))
    return d / "first.clf", d / "second.clf"


@pytest.fixture(scope="module")
def halves(sim_drift, tmp_path_factory):
    """The drifting simulated log cut at its middle scan, the first part run, and one run of the whole."""
    d = tmp_path_factory.mktemp("halves")
    truth = np.loadtxt(sim_drift / "ground_truth.txt")
    mid = truth.shape[0] // 2
    first, second = _split(sim_drift / "sim.clf", mid, d)
    opts = ["--particles", "10", "--seed", "1", "-q"]
    assert main(["run", str(first), "--out", str(d / "A")] + opts) == 0
    assert main(["run", str(sim_drift / "sim.clf"), "--out", str(d / "whole")] + opts) == 0
    return d, first, second, truth, mid, opts


def _check_whole(out, whole, sim, truth):
    """Every scan of the whole log, in order with its own stamp; the whole log's relations as good as one
    run's, and the poses where the ground truth has them (the first part's frame is the truth's)."""
    stamps, poses = read_trajectory(out / "trajectory.txt")
    ref_stamps, _ = read_trajectory(whole / "trajectory.txt")
    assert stamps == ref_stamps and len(stamps) == truth.shape[0]
    est = evaluate_files(out / "trajectory.txt", sim / "relations.txt")
    one = evaluate_files(whole / "trajectory.txt", sim / "relations.txt")
    assert est["matched"] == one["matched"] > 0
    assert est["trans_mean"] < 1.25 * one["trans_mean"] + 0.005, (est, one)
    assert est["rot_mean"] < 1.25 * one["rot_mean"] + 0.1
    err = np.hypot(*(poses[:, :2] - truth[:, 1:3]).T)
    assert np.percentile(err, 95) < 0.15
    return est


def test_continue_finds_the_start_on_the_earlier_map(halves, sim_drift, capsys):
    """No --initialPose: the second part's first pose found by global localization on the first part's map,
    the outputs over both parts within a quarter of one uninterrupted run's error."""
    d, _, second, truth, mid, opts = halves
    capsys.readouterr()
    assert main(["run", str(second), "--continue", str(d / "A"), "--out", str(d / "B")] + opts[:-1]) == 0
    err = capsys.readouterr().err
    assert "global localization" in err and "Traceback" not in err
    m = json.loads((d / "B" / "metrics.json").read_text())
    c = m["continued"]
    assert c["how"].startswith("global") and c["scans"] == mid
    assert np.hypot(*(np.array(c["pose"][:2]) - truth[mid, 1:3])) < 0.15
    assert len(m["logs"]) == 2 and m["scans"] == truth.shape[0]
    _check_whole(d / "B", d / "whole", sim_drift, truth)
    # the particles started from the earlier map: the filter's own poses of the second part are the truth's
    # to centimetres (started on an empty map at the same pose they drift 0.3-0.4 m before the back end)
    _, online = read_trajectory(d / "B" / "trajectory.online.txt")
    assert np.percentile(np.hypot(*(online[mid:, :2] - truth[mid:, 1:3]).T), 95) < 0.1


def test_continue_from_a_given_pose_and_again(halves, sim_drift, tmp_path):
    """--initialPose (the truth at the cut); a run continuing a continued run reads both earlier logs."""
    d, first, second, truth, mid, opts = halves
    pose = ",".join(f"{v:.6f}" for v in truth[mid, 1:4])
    assert main(["run", str(second), "--continue", str(d / "A"), "--out", str(tmp_path / "B"),
                 "--initialPose", pose] + opts) == 0
    m = json.loads((tmp_path / "B" / "metrics.json").read_text())
    assert m["continued"]["how"].startswith("given")
    _check_whole(tmp_path / "B", d / "whole", sim_drift, truth)
    # the second part once more on top of both: three logs' scans, the second part's twice
    assert main(["run", str(second), "--continue", str(tmp_path / "B"), "--out", str(tmp_path / "C"),
                 "--initialPose", pose] + opts) == 0
    m = json.loads((tmp_path / "C" / "metrics.json").read_text())
    assert len(m["logs"]) == 3 and m["scans"] == truth.shape[0] + (truth.shape[0] - mid)


def test_continue_a_ros2_bag(halves, sim_drift, tmp_path):
    """The second part as a ROS 2 bag continuing the CARMEN first part."""
    pytest.importorskip("rosbags")
    d, _, second, truth, mid, opts = halves
    bag = tmp_path / "bag"
    assert main(["convert", str(second), "--to", "bag2", "--out", str(bag), "-q"]) == 0
    pose = ",".join(f"{v:.6f}" for v in truth[mid, 1:4])
    assert main(["run", str(bag), "--continue", str(d / "A"), "--out", str(tmp_path / "B"),
                 "--initialPose", pose] + opts) == 0
    est = evaluate_files(tmp_path / "B" / "trajectory.txt", sim_drift / "relations.txt")
    one = evaluate_files(d / "whole" / "trajectory.txt", sim_drift / "relations.txt")
    assert est["matched"] == one["matched"] and est["trans_mean"] < 1.25 * one["trans_mean"] + 0.005


def test_continue_bad_inputs_are_one_line(halves, tmp_path, capsys):
    d, first, second, truth, mid, opts = halves
    cases = [
        (["run", str(second), "--continue", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")], "no such folder"),
        (["run", str(second), "--initialPose", "0,0,0", "--out", str(tmp_path / "x")], "--continue"),
        (["run", str(second), "--continue", str(d / "A"), "--initialPose", "1,2", "--out", str(tmp_path / "x")],
         "three numbers"),
        (["run", str(second), "--continue", str(tmp_path), "--out", str(tmp_path / "x")], "missing"),
    ]
    for argv, words in cases:
        capsys.readouterr()
        assert main(argv + ["-q"]) == 2, argv
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
