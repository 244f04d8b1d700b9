"""The same log, config and seed give bit-identical outputs whatever the number of threads."""

import os
import subprocess
import sys

import numpy as np

from conftest import shared_log
from helpers import StopAt


def _run(log, out, threads, extra=()):
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    cmd = [sys.executable, "-m", "rbpf", "run", *([log] if log else []), "--out", str(out), "--particles", "10",
           "--linearUpdate", "0.5", "--angularUpdate", "0.5", "--seed", "3", *extra]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return out


def _intel_head(tmp_path, lines=4000):
    """The first ``lines`` lines of intel.clf (skips the test when the public logs are absent)."""
    src = shared_log("intel", "intel.clf")
    head = tmp_path / "intel_head.clf"
    with open(src) as f, open(head, "w") as g:
        for k, line in enumerate(f):
            if k >= lines:
                break
            g.write(line)
    return head


def _same(a, b):
    for f in ("trajectory.txt", "map.npy", "map.pgm"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f


def _sample_head(tmp_path, lines=4200):
    """The first ``lines`` lines of the bundled sample: two thirds of its scans, past the first loop closures."""
    import gzip

    from rbpf.prepare import sample_log_path

    head = tmp_path / "sample_head.clf"
    with gzip.open(sample_log_path(), "rt") as f, open(head, "w") as g:
        for k, line in enumerate(f):
            if k >= lines:
                break
            g.write(line)
    return head


def test_threads_do_not_change_the_result_sample(tmp_path):
    head = str(_sample_head(tmp_path))
    _same(_run(head, tmp_path / "t1", 1), _run(head, tmp_path / "t2", 2))


def test_threads_do_not_change_the_result_intel_prefix(tmp_path):
    head = _intel_head(tmp_path)
    _same(_run(str(head), tmp_path / "t1", 1), _run(str(head), tmp_path / "t2", 2))


def test_resume_equals_uninterrupted_intel_prefix(tmp_path):
    from rbpf.cli import main
    from rbpf.config import Config
    from rbpf.pipeline import RunJob

    head = _intel_head(tmp_path)
    cfg = Config(particles=10, linearUpdate=0.5, angularUpdate=0.5, seed=2)
    full, part = tmp_path / "full", tmp_path / "part"
    RunJob(str(head), full, cfg, progress=False).run()
    RunJob(str(head), part, cfg, progress=False, stop=StopAt(700), checkpoint_every=25).run()
    assert main(["run", "--resume", str(part)]) == 0
    assert (part / "trajectory.txt").read_bytes() == (full / "trajectory.txt").read_bytes()


def test_resume_equals_uninterrupted_sample(tmp_path):
    from rbpf.cli import main
    from rbpf.config import Config
    from rbpf.pipeline import RunJob

    cfg = Config(particles=10, seed=4)
    full, part = tmp_path / "full", tmp_path / "part"
    RunJob(None, full, cfg, progress=False).run()
    RunJob(None, part, cfg, progress=False, stop=StopAt(150), checkpoint_every=10).run()
    assert (part / "trajectory.txt").read_bytes() != (full / "trajectory.txt").read_bytes()   # it did stop
    assert main(["run", "--resume", str(part)]) == 0
    _same(part, full)


def test_kept_beams_equal_the_log_read_again(tmp_path, monkeypatch):
    """The final map and the refinement read the beams the filter kept; with no room to keep them they read
    the log again, and every output is the same."""
    import rbpf.scanstore as S
    from rbpf.config import Config
    from rbpf.logs import open_log
    from rbpf.pipeline import RunJob
    from rbpf.prepare import sample_log_path

    cfg = Config(particles=5, seed=2)
    kept, again = tmp_path / "kept", tmp_path / "again"
    RunJob(None, kept, cfg, progress=False).run()
    monkeypatch.setattr(S, "SCAN_CACHE_BYTES", 0)
    cache = S.ScanCache()
    cache.add(next(iter(open_log(sample_log_path()))))
    assert cache.full and not cache.items
    RunJob(None, again, cfg, progress=False).run()
    _same(kept, again)
    assert (kept / "trajectory.online.txt").read_bytes() == (again / "trajectory.online.txt").read_bytes()


def test_scan_cache_gives_back_every_scan_it_kept(monkeypatch):
    """Scans of different widths and angle arrays, across chunk boundaries: each comes back as it went in
    (float32 ranges), in order."""
    import types

    from rbpf.scanstore import ScanCache

    monkeypatch.setattr(ScanCache, "CHUNK", 50)
    rng = np.random.default_rng(4)
    scans = []
    for k in range(40):
        nb = int(rng.integers(1, 31))
        angles = np.linspace(-1.0, 1.0, nb) if k % 7 else np.linspace(-2.0, 2.0, nb)
        scans.append(types.SimpleNamespace(ranges=rng.uniform(0.0, 30.0, nb), angles=angles,
                                           laser_pose=rng.normal(size=3)))
    cache = ScanCache()
    for s in scans:
        cache.add(s)
    assert not cache.full and len(cache.items) == len(scans)
    got = list(cache.items)
    assert len(got) == len(scans)
    for s, g in zip(scans, got):
        np.testing.assert_array_equal(g.ranges, s.ranges.astype(np.float32))
        np.testing.assert_array_equal(g.angles, s.angles)
        np.testing.assert_array_equal(g.laser_pose, s.laser_pose)
    np.testing.assert_array_equal(cache.items[17].ranges, scans[17].ranges.astype(np.float32))
