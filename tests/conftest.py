import os
import sys

import pytest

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
