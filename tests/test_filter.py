import filecmp
import json

import numpy as np
import pytest

from rbpf.cli import main
from rbpf.accuracy import evaluate_files
from rbpf.logs import open_log
from helpers import odometry_error


@pytest.fixture(scope="module")
def run_drift(sim_drift, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert main(["run", str(sim_drift / "sim.clf"), "--out", str(out), "--particles", "20",
                 "--linearUpdate", "0.5", "--angularUpdate", "0.5", "--seed", "7"]) == 0
    return out


def test_filter_beats_drifting_odometry(sim_drift, run_drift):
    odo = odometry_error(sim_drift)
    est = evaluate_files(run_drift / "trajectory.txt", sim_drift / "relations.txt")
    assert est["coverage"] == 1.0
    assert odo["trans_mean"] > 0.5                  # the odometry really drifts
    assert est["trans_mean"] < 0.1 * odo["trans_mean"], (est, odo)
    assert est["trans_mean"] < 2 * 0.05                # within two map cells
    assert est["rot_mean"] < 0.1 * odo["rot_mean"]


def test_many_particle_matching_beats_drifting_odometry(sim_drift, run_drift, tmp_path, monkeypatch):
    """From MANY_PARTICLES particles on, the filter matches the cheap way by itself (the climb's last rounds
    replaced by the fit, one beam in four while the score is smoothed, the particles' maps tracing only the
    hits' last 1.5 m) and says so; on the simulated loop it holds the same bounds (with the threshold lowered
    to the test's 20 particles: another trajectory, so the choice is in use, and smaller maps)."""
    from rbpf.config import Config

    monkeypatch.setattr(Config, "MANY_PARTICLES", 20)
    out = tmp_path / "many"
    assert main(["run", str(sim_drift / "sim.clf"), "--out", str(out), "--particles", "20",
                 "--linearUpdate", "0.5", "--angularUpdate", "0.5", "--seed", "7"]) == 0
    odo = odometry_error(sim_drift)
    est = evaluate_files(out / "trajectory.txt", sim_drift / "relations.txt")
    assert est["coverage"] == 1.0
    assert est["trans_mean"] < 0.1 * odo["trans_mean"], (est, odo)
    assert est["trans_mean"] < 2 * 0.05
    assert est["rot_mean"] < 0.1 * odo["rot_mean"]
    assert not filecmp.cmp(out / "trajectory.txt", run_drift / "trajectory.txt", shallow=False)
    metrics = [json.loads((d / "metrics.json").read_text()) for d in (out, run_drift)]
    assert metrics[0]["matching"]["many_particles"] and not metrics[1]["matching"]["many_particles"]
    assert metrics[0]["maps_mb_peak"] < 0.8 * metrics[1]["maps_mb_peak"], [m["maps_mb_peak"] for m in metrics]
    assert "# many-particle matching: on" in (out / "config.toml").read_text()


def test_outputs(sim_drift, run_drift):
    lines = (run_drift / "trajectory.txt").read_text().splitlines()
    stamps = [s.stamp_str for s in open_log(sim_drift / "sim.clf")]
    assert [ln.split()[0] for ln in lines] == stamps            # every scan, in time order, as printed
    tum = (run_drift / "trajectory.tum").read_text().splitlines()
    assert len(tum) == len(lines) and len(tum[0].split()) == 8
    m = json.loads((run_drift / "metrics.json").read_text())
    assert m["scans"] == len(stamps) and 0 < m["updates"] < m["scans"]
    assert set(m["stages_s"]) >= {"motion", "matching", "proposal", "mapping", "resampling", "outputs"}
    cfg = (run_drift / "config.toml").read_text()
    assert "particles = 20" in cfg and "maxRange = " in cfg
    for f in ("map.pgm", "map.yaml", "map.png", "map.npy"):
        assert (run_drift / f).exists()
    png = (run_drift / "trajectory.png").read_bytes()     # the map with the paths: a PNG at most 1600 px wide
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and 800 <= int.from_bytes(png[16:20], "big") <= 1600


def test_another_seed_another_trajectory(sim_drift, run_drift, tmp_path):
    """The seed is the run's one source of randomness: another seed, another trajectory (the same seed gives
    the same outputs byte for byte: tests/test_determinism.py reproduces whole runs four ways)."""
    other = tmp_path / "other"
    assert main(["run", str(sim_drift / "sim.clf"), "--out", str(other), "--particles", "20",
                 "--linearUpdate", "0.5", "--angularUpdate", "0.5", "--seed", "8"]) == 0
    assert not filecmp.cmp(other / "trajectory.txt", run_drift / "trajectory.txt", shallow=False)


def test_sigterm_leaves_the_outputs_so_far(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from rbpf.checkpoint import NAME

    out = tmp_path / "run"
    # 300 particles on the sample: about a minute of work, so the signal always lands mid-run; the first
    # checkpoint (after 5 updates) says the filter is running
    p = subprocess.Popen([sys.executable, "-m", "rbpf", "run", "--out", str(out), "--particles", "300",
                          "--checkpoint-every", "5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 600
    while not (out / NAME).exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert p.poll() is None, "the run ended before its first checkpoint"
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 143, err
    assert "interrupted by SIGTERM" in err
    lines = (out / "trajectory.txt").read_text().splitlines()
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] == "SIGTERM" and len(lines) == m["scans"] > 0
    assert (out / "map.pgm").exists()
    assert not [f for f in os.listdir(out) if f.endswith(".tmp")]


def test_odometry_jump_is_cut_out(sim_drift, tmp_path):
    # shift all odometry after the middle of the log by 5 m: a glitch, not motion
    src = (sim_drift / "sim.clf").read_text().splitlines(keepends=True)
    mid = len(src) // 2
    out_lines = []
    for k, line in enumerate(src):
        tok = line.split()
        if k > mid and tok and tok[0] == "ODOM":
            tok[1] = f"{float(tok[1]) + 5.0:.6f}"
            line = " ".join(tok) + "\n"
        elif k > mid and tok and tok[0] == "FLASER":
            n = int(tok[1])
            for i in (n + 2, n + 5):                       # laser x and odometry x
                tok[i] = f"{float(tok[i]) + 5.0:.6f}"
            line = " ".join(tok) + "\n"
        out_lines.append(line)
    log = tmp_path / "jump.clf"
    log.write_text("".join(out_lines))
    out = tmp_path / "run"
    assert main(["run", str(log), "--out", str(out), "--particles", "20", "--linearUpdate", "0.5",
                 "--angularUpdate", "0.5", "--seed", "7"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert len(m["odometry_jumps"]) == 1 and abs(m["odometry_jumps"][0]["metres"] - 5.0) < 0.5
    est = evaluate_files(out / "trajectory.txt", sim_drift / "relations.txt")
    assert est["trans_mean"] < 2 * 0.05          # as good as without the jump: within two cells


def test_depletion_is_reported(run_drift):
    m = json.loads((run_drift / "metrics.json").read_text())
    a = m["ancestors"]
    assert a["depth"] == 10 and 1 <= a["min"] <= a["mean"] <= 20
    assert (m["depletion_warning"] is None) == (a["longest_run_of_one"] < 50)


def test_depletion_warning_names_the_run():
    """All particles of one ancestor for DEPLETION_WARN updates in a row: a warning naming the run's length
    and start; one update short of it, none."""
    from rbpf.report import DEPLETION_WARN, ancestry

    counts = [3] * 7 + [1] * DEPLETION_WARN + [2] * 5
    summary, warning = ancestry(counts)
    assert summary["longest_run_of_one"] == DEPLETION_WARN and summary["updates_with_one"] == DEPLETION_WARN
    assert summary["min"] == 1 and summary["mean"] == pytest.approx(sum(counts) / len(counts))
    assert f"for {DEPLETION_WARN} consecutive updates (from update 7)" in warning
    assert ancestry([3] * 7 + [1] * (DEPLETION_WARN - 1) + [2] * 5)[1] is None


def test_refine_scans_matches_every_scan_against_the_final_map(sim_drift, run_drift, tmp_path):
    # the default run refines; without refinement and loop closure trajectory.txt is the filter's own (online)
    # trajectory
    out = tmp_path / "plain"
    assert main(["run", str(sim_drift / "sim.clf"), "--out", str(out), "--particles", "20",
                 "--linearUpdate", "0.5", "--angularUpdate", "0.5", "--seed", "7", "--refineScans", "false",
                 "--loopClosure", "false"]) == 0
    assert not (out / "trajectory.online.txt").exists()
    assert (out / "trajectory.txt").read_bytes() == (run_drift / "trajectory.online.txt").read_bytes()
    plain = evaluate_files(out / "trajectory.txt", sim_drift / "relations.txt")
    refined = evaluate_files(run_drift / "trajectory.txt", sim_drift / "relations.txt")
    assert refined["coverage"] == 1.0
    assert refined["rot_mean"] < plain["rot_mean"]
    assert refined["trans_mean"] < plain["trans_mean"]
    # the map is the same (refinement moves only the trajectory, and on this log every loop closure agrees with
    # the filter, so the graph leaves its path as it is)
    assert json.loads((run_drift / "metrics.json").read_text())["loop_closure"]["max_correction_m"] == 0.0
    assert (out / "map.npy").read_bytes() == (run_drift / "map.npy").read_bytes()


def test_online_trajectory_composes_odometry_between_updates(sim_drift, run_drift):
    from rbpf.outputs import read_trajectory
    from rbpf.poses import relative

    stamps, online = read_trajectory(run_drift / "trajectory.online.txt")
    odom = np.array([s.odom for s in open_log(sim_drift / "sim.clf")])
    m = json.loads((run_drift / "metrics.json").read_text())
    # between two updates a scan's pose moves from the previous scan's by exactly the odometry increment
    # (to the 1e-6 of the printed poses); at an update it jumps to the filter's estimate
    same = [np.allclose(relative(online[k - 1], online[k]), relative(odom[k - 1], odom[k]), atol=2e-5)
            for k in range(1, len(stamps))]
    assert len(same) - sum(same) == m["updates"] - 1, (len(same) - sum(same), m["updates"])
