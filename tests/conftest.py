import math
import os
import sys

import pytest

# Under pytest-xdist each worker has a core to itself: numba's threads are shared out among the workers so
# that they do not contend (a test that needs a thread count sets NUMBA_NUM_THREADS for its own subprocess).
if "PYTEST_XDIST_WORKER_COUNT" in os.environ:
    os.environ.setdefault("NUMBA_NUM_THREADS", str(max(1, (os.cpu_count() or 1)
                                                       // int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))))

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
SHARED = os.path.abspath(os.path.join(HERE, "..", "..", "shared", "datasets"))


def shared_log(*parts):
    """Path of a public benchmark file in ../shared/datasets, or skip the test with the reason."""
    p = os.path.join(SHARED, *parts)
    if not os.path.exists(p):
        pytest.skip(f"public benchmark file {os.path.join(*parts)} not found in {SHARED} "
                    "(see datasets/README.md for how to get the logs)")
    return p


@pytest.fixture(scope="session")
def sim_drift(tmp_path_factory):
    """A simulated log with drifting odometry and its ground truth."""
    from rbpf.sim import SimConfig, simulate

    d = tmp_path_factory.mktemp("sim_drift")
    simulate(d, SimConfig(seed=3, loops=1))
    return d


@pytest.fixture(scope="session")
def sim_exact(tmp_path_factory):
    from rbpf.sim import SimConfig, simulate

    d = tmp_path_factory.mktemp("sim_exact")
    simulate(d, SimConfig(seed=4, loops=1, odom_noise=False))
    return d


def without_odometry(src, dst):
    """The log with its odometry removed: no ODOM lines, every FLASER robot pose at the origin."""
    with open(src) as f, open(dst, "w") as g:
        for line in f:
            t = line.split()
            if not t or t[0] == "ODOM":
                continue
            if t[0] == "FLASER":
                n = int(t[1])
                lx, ly, lt, rx, ry, rt = map(float, t[2 + n:8 + n])
                c, s = math.cos(rt), math.sin(rt)
                mount = (c * (lx - rx) + s * (ly - ry), -s * (lx - rx) + c * (ly - ry), lt - rt)
                t[2 + n:8 + n] = [f"{v:.6f}" for v in mount] + ["0", "0", "0"]
                line = " ".join(t) + "\n"
            g.write(line)
