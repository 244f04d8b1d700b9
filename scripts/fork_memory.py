#!/usr/bin/env python3
"""Copy-on-write memory: the raw-odometry map of a log, forked N times, each fork then integrating one
more scan. Reports the pool's bytes against one map plus the tiles those scans touched.

    python scripts/fork_memory.py ../shared/datasets/intel/intel.clf --forks 100
"""

import argparse
import sys

import numpy as np

from rbpf.config import Config
from rbpf.grid import GridSet
from rbpf.logs import open_log
from rbpf.mapper import integrate_scan
from rbpf.prepare import effective_config, sensor_model


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("log")
    ap.add_argument("--forks", type=int, default=100)
    a = ap.parse_args(argv)
    cfg = effective_config(Config(), a.log)
    model = sensor_model(cfg)
    g = GridSet(1, cfg.delta, cfg.tileShift, prior=cfg.lPrior)
    scans = iter(open_log(a.log))
    last = None
    for s in scans:
        integrate_scan(g, [0], s.odom[None], s.laser_pose, s.ranges, s.angles, model)
        last = s
    one_map = g.tiles_in_use
    g.fork(np.zeros(a.forks, dtype=int))
    after_fork = g.tiles_in_use
    rng = np.random.default_rng(0)
    poses = last.odom[None] + rng.normal(0, [0.05, 0.05, 0.02], (a.forks, 3))
    integrate_scan(g, np.arange(a.forks), poses, last.laser_pose, last.ranges, last.angles, model)
    touched = g.tiles_in_use - one_map
    tb = g.tile_bytes
    used = g.tiles_in_use * tb
    bound = (one_map + touched) * tb * 1.2
    print(f"one map: {one_map} tiles = {one_map * tb / 1e6:.1f} MB; after {a.forks} forks: {after_fork} tiles "
          f"(no copy); after each fork integrated one scan: {g.tiles_in_use} tiles = {used / 1e6:.1f} MB "
          f"({touched} tiles written, {touched / a.forks:.1f} per fork; a dense copy per fork would be "
          f"{a.forks * one_map * tb / 1e6:.0f} MB); bound one map + touched tiles + 20% = {bound / 1e6:.1f} MB "
          f"-> {'OK' if used <= bound else 'OVER'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
