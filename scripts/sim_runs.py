"""The filter at the defaults on simulated logs, against the simulator's truth: the walls of the final map
(precision / recall within one cell and within two), each path's distance from the true poses, the error on
the simulator's relations, the ranges the run chose, its peak memory and wall time, one whole `rbpf run`
process a seed, as a markdown table (`python scripts/bench.py simruns --record` puts it in
docs/benchmarks.md).

    python scripts/sim_runs.py [--out DIR] [--seeds 0 1 2] [--only NAME ...]

The logger is the one of a real ROBOTLASER1 log: its max_range field 81.9 m, its no-returns coded 81.83 and
81.91 m, 12 % of its readings no-returns, its real readings under 22 m. Its twin drives the same world and
path with a plain 30 m FLASER laser, 1 % no-returns: the difference between the two rows is what the
logger's ranges cost, the rest is the filter's own drift.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from rbpf.accuracy import evaluate, read_relations
from rbpf.outputs import read_trajectory
from rbpf.sim import SimConfig, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench import measure, rbpf  # noqa: E402  (whole processes, timed as the bench times them)
from helpers import precision_recall  # noqa: E402  (the tests' wall figures, the same as the suite's)

LOGS = {
    "logger (ROBOTLASER1, 81.9 m field, no-returns 81.83 / 81.91 m, 12 %)":
        SimConfig(seed=11, loops=1, robotlaser=True, range_field=81.9, no_return_codes=(81.83, 81.91),
                  dropout=0.12),
    "its twin (FLASER, 30 m, 1 % no-returns)": SimConfig(seed=11, loops=1),
}

HEADER = ["log (drifting odometry)", "seed", "walls within 1 cell: precision / recall", "within 2 cells",
          "`trajectory.txt` from the truth: median / max", "`trajectory.online.txt`: median / max",
          "relations", "ranges chosen", "peak memory", "wall"]


def _from_truth(path, truth) -> str:
    stamps, poses = read_trajectory(path)
    true = dict(zip(*read_trajectory(truth)))
    e = np.array([np.hypot(*(p[:2] - true[s][:2])) for s, p in zip(stamps, poses)])
    return f"{np.median(e):.3f} / {e.max():.3f} m"


def run(name, sc, root: Path, seed: int) -> list:
    """The row of log ``name`` at ``seed``: the log simulated under ``root`` (once), then `rbpf run` on it."""
    d = root / "".join(ch if ch.isalnum() else "_" for ch in name)
    if not (d / "sim.clf").exists():
        simulate(d, sc)
    out = d / f"run{seed}"
    run_ = measure(rbpf("run", d / "sim.clf", "--out", out, "--seed", seed, "--quiet"))
    p1, r1 = precision_recall(out / "map.yaml", d)
    p2, r2 = precision_recall(out / "map.yaml", d, tolerance=2)
    stamps, poses = read_trajectory(out / "trajectory.txt")
    rel = evaluate(stamps, poses, read_relations(d / "relations.txt"))
    ranges = json.loads((out / "metrics.json").read_text())["ranges"]
    truth = d / "ground_truth.txt"
    return [name, str(seed), f"{p1:.3f} / {r1:.3f}", f"{p2:.3f} / {r2:.3f}",
            _from_truth(out / "trajectory.txt", truth), _from_truth(out / "trajectory.online.txt", truth),
            f"{rel['trans_mean']:.4f} m, {rel['rot_mean']:.3f} deg",
            f"maxRange {ranges['maxRange']:.2f} m, maxUrange {ranges['maxUrange']:g} m",
            f"{run_['peak_mb']:.0f} MB", f"{run_['wall_s']:.0f} s"]


def table(root: Path, seeds, only=None) -> list:
    rows = [HEADER]
    for name, sc in LOGS.items():
        if only and not any(o in name for o in only):
            continue
        for seed in seeds:
            rows.append(run(name, sc, root, seed))
            print(" | ".join(rows[-1]), flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", help="keep the logs and runs here (default: a temporary folder)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--only", nargs="+", help="logs whose name contains one of these")
    a = ap.parse_args(argv)
    if a.out:
        table(Path(a.out), a.seeds, a.only)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            table(Path(tmp), a.seeds, a.only)
    return 0


if __name__ == "__main__":
    sys.exit(main())
