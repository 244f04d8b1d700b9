"""scripts/relations_from_corrected.py: relations from a corrected log whose timestamps cannot be matched."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from rbpf.accuracy import evaluate_files
from rbpf.poses import relative

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "relations_from_corrected.py"


def _script():
    spec = importlib.util.spec_from_file_location("relations_from_corrected", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _corrected_log(sim_dir: Path, out: Path, every: int = 3, drop: int = 4):
    """The simulated log's laser lines, one in ``every``, with the true robot poses and the timestamps printed
    as csail's corrected log prints them (6 significant digits, all alike); the ``drop``-th kept scan's first
    reading altered so it is found nowhere. Returns the true poses of the kept scans, in order, None for the
    altered one."""
    truth = [ln.split() for ln in (sim_dir / "ground_truth.txt").read_text().splitlines()]
    lasers = [ln for ln in (sim_dir / "sim.clf").read_text().splitlines() if ln.startswith("FLASER")]
    assert len(lasers) == len(truth)
    kept, lines = [], []
    for k in range(0, len(lasers), every):
        tok = lasers[k].split()
        n = int(tok[1])
        pose = [float(v) for v in truth[k][1:4]]
        tok[5 + n:8 + n] = [f"{v:.6f}" for v in pose]
        tok[8 + n] = f"{float(tok[8 + n]):.5e}"
        if len(kept) == drop:
            tok[2] = f"{float(tok[2]) + 0.5:.3f}"
            pose = None
        kept.append((truth[k][0], pose))
        lines.append(" ".join(tok))
    out.write_text("ODOM 0 0 0 0 0 0 1.00000e+03 x 0\n" + "\n".join(lines) + "\n")
    return kept


def test_relations_are_the_corrected_poses_between_the_raw_timestamps(sim_drift, tmp_path):
    sim_dir = Path(sim_drift)
    kept = _corrected_log(sim_dir, tmp_path / "corrected.log")
    out = tmp_path / "r.txt"
    _script().main([str(sim_dir / "sim.clf"), str(tmp_path / "corrected.log"), "--out", str(out), "--gaps", "1", "2"])
    rows = [ln.split() for ln in out.read_text().splitlines()]
    found = [(s, p) for s, p in kept if p is not None]
    assert len(found) == len(kept) - 1
    want = []
    for gap in (1, 2):
        for k in range(len(found) - gap):
            (s1, p1), (s2, p2) = found[k], found[k + gap]
            want.append((s1, s2, *relative(np.array(p1), np.array(p2))))
    assert len(rows) == len(want)
    for r, w in zip(rows, want):
        assert (r[0], r[1]) == (w[0], w[1])          # the raw log's timestamps, not the corrected log's
        assert float(r[2]) == pytest.approx(w[2], abs=2e-6) and float(r[3]) == pytest.approx(w[3], abs=2e-6)
        assert float(r[7]) == pytest.approx(w[4], abs=2e-6)
    # the ground truth itself scores zero against them; the drifting odometry does not
    truth = tmp_path / "truth.txt"
    truth.write_text((sim_dir / "ground_truth.txt").read_text())
    assert evaluate_files(str(truth), str(out))["trans_mean"] < 1e-5
    odo = tmp_path / "odom.txt"
    odo.write_text("".join(f"{t.split()[-3]} {t.split()[-6]} {t.split()[-5]} {t.split()[-4]}\n"
                           for t in (sim_dir / "sim.clf").read_text().splitlines() if t.startswith("FLASER")))
    assert evaluate_files(str(odo), str(out))["trans_mean"] > 1e-3


def test_a_corrected_log_with_no_raw_scan_is_a_clear_error(sim_drift, tmp_path):
    sim_dir = Path(sim_drift)
    (tmp_path / "c.log").write_text("FLASER 3 1.0 2.0 3.0 0 0 0 0 0 0 1.0e+03 x 0\n")
    with pytest.raises(SystemExit, match="none of its 1 scans found"):
        _script().main([str(sim_dir / "sim.clf"), str(tmp_path / "c.log"), "--out", str(tmp_path / "r.txt")])
    (tmp_path / "bad.log").write_text("FLASER 3 1.0 2.0 x 0 0 0 0 0 0 1.0e+03 x 0\n")
    with pytest.raises(SystemExit, match=r"bad.log:1: FLASER"):
        _script().main([str(sim_dir / "sim.clf"), str(tmp_path / "bad.log"), "--out", str(tmp_path / "r.txt")])
