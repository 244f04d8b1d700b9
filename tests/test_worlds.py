"""The filter on simulated worlds unlike the bundled ring: long plain corridors, a big open hall, a short-range
270-degree laser, strong rotational drift."""

import pytest

from rbpf.accuracy import evaluate_files
from helpers import odometry_error

WORLDS = {   # simulated logs unlike the ring: name -> (simulator options, bound on the mean relation error in m)
    # bounds: twice the error measured when the test was written, each far under the odometry's (in brackets)
    "corridor": (dict(world="corridor"), 0.6),                          # plain 2 m corridors, 60 m (4.0 m)
    "hall": (dict(world="hall"), 0.08),                                 # a 40 x 30 m hall, six pillars (2.2 m)
    "laser270": (dict(beams=541, fov_deg=270.0, max_range=8.0), 0.06),  # a short-range 270-degree laser (0.8 m)
    "rotdrift": (dict(rot_scale=1.08, rot_bias=0.04), 0.09),            # strong rotational drift (3.0 m)
}


@pytest.mark.parametrize("name", sorted(WORLDS))
def test_filter_on_worlds_unlike_the_ring(name, tmp_path):
    from rbpf.config import Config
    from rbpf.pipeline import RunJob
    from rbpf.sim import SimConfig, simulate

    opts, bound = WORLDS[name]
    info = simulate(tmp_path / "sim", SimConfig(seed=1, loops=1, **opts))
    rel = str(tmp_path / "sim" / "relations.txt")
    RunJob(info["log"], tmp_path / "run", Config(particles=10), progress=False).run()
    odom = odometry_error(tmp_path / "sim")["trans_mean"]
    err = evaluate_files(tmp_path / "run" / "trajectory.txt", rel)["trans_mean"]
    assert err <= bound, (name, err, odom)
    assert err <= odom / 5, (name, err, odom)
