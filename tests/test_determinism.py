"""The same log, config and seed give bit-identical outputs whatever the number of threads."""

import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import shared_log
from helpers import StopAt


def _run(log, out, threads, cfg_args):
    """``rbpf run`` in a subprocess with ``threads`` numba threads."""
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    cmd = [sys.executable, "-m", "rbpf", "run", *([log] if log else []), "--out", str(out), *cfg_args]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return out


def _other_threads():
    """A thread count other than this process's (the runs below compare the two)."""
    import numba

    return 2 if numba.get_num_threads() == 1 else 1


def _same(a, b):
    for f in ("trajectory.txt", "map.npy", "map.pgm"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f


# One uninterrupted run of each log, in this process, that the tests below reproduce another way: with
# another number of threads, resumed from a checkpoint, or with the log read again instead of kept.
SAMPLE = dict(particles=10, seed=4)
INTEL = dict(particles=10, linearUpdate=0.5, angularUpdate=0.5, seed=2)


def _config(params):
    from rbpf.config import Config

    return Config(**params)


def _args(params):
    """The same parameters as options of ``rbpf run``."""
    return [a for k, v in params.items() for a in (f"--{k}", str(v))]


@pytest.fixture(scope="module")
def sample_run(tmp_path_factory):
    from rbpf.pipeline import RunJob

    out = tmp_path_factory.mktemp("sample_full")
    RunJob(None, out, _config(SAMPLE), progress=False).run()
    return out


@pytest.fixture(scope="module")
def intel_run(tmp_path_factory):
    """The first 4000 lines of intel.clf (skips when the public logs are absent) and its run."""
    from rbpf.pipeline import RunJob

    src = shared_log("intel", "intel.clf")
    d = tmp_path_factory.mktemp("intel_head")
    head = d / "intel_head.clf"
    with open(src) as f, open(head, "w") as g:
        for k, line in enumerate(f):
            if k >= 4000:
                break
            g.write(line)
    RunJob(str(head), d / "full", _config(INTEL), progress=False).run()
    return head, d / "full"


def test_threads_do_not_change_the_result_sample(sample_run, tmp_path):
    _same(_run(None, tmp_path / "t", _other_threads(), _args(SAMPLE)), sample_run)


def test_threads_do_not_change_the_result_intel_prefix(intel_run, tmp_path):
    head, full = intel_run
    _same(_run(str(head), tmp_path / "t", _other_threads(), _args(INTEL)), full)


def test_resume_equals_uninterrupted_intel_prefix(intel_run, tmp_path):
    from rbpf.cli import main
    from rbpf.pipeline import RunJob

    head, full = intel_run
    part = tmp_path / "part"
    RunJob(str(head), part, _config(INTEL), progress=False, stop=StopAt(700), checkpoint_every=25).run()
    assert main(["run", "--resume", str(part)]) == 0
    assert (part / "trajectory.txt").read_bytes() == (full / "trajectory.txt").read_bytes()


def test_resume_equals_uninterrupted_sample(sample_run, tmp_path):
    from rbpf.cli import main
    from rbpf.pipeline import RunJob

    part = tmp_path / "part"
    m = RunJob(None, part, _config(SAMPLE), progress=False, stop=StopAt(150), checkpoint_every=10).run()
    # it stopped as Ctrl-C stops it: the outputs of the scans so far, and a checkpoint to go on from
    assert m["interrupted"] == "SIGINT" and (part / "checkpoint.npz").exists()
    assert len((part / "trajectory.txt").read_text().splitlines()) == 150
    assert main(["run", "--resume", str(part)]) == 0
    _same(part, sample_run)


def test_kept_beams_equal_the_log_read_again(sample_run, tmp_path, monkeypatch):
    """The final map and the refinement read the beams the filter kept; with no room to keep them they read
    the log again, and every output is the same."""
    import rbpf.scanstore as S
    from rbpf.logs import open_log
    from rbpf.pipeline import RunJob
    from rbpf.prepare import sample_log_path

    again = tmp_path / "again"
    monkeypatch.setattr(S, "SCAN_CACHE_BYTES", 0)
    cache = S.ScanCache()
    cache.add(next(iter(open_log(sample_log_path()))))
    assert cache.full and not cache.items
    RunJob(None, again, _config(SAMPLE), progress=False).run()
    _same(sample_run, again)
    assert (sample_run / "trajectory.online.txt").read_bytes() == (again / "trajectory.online.txt").read_bytes()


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
