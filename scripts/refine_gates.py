#!/usr/bin/env python3
"""The refinement's gate measured on one log: one whole ``rbpf run``, whose refinement (the last stage, after
the filter, the loop closure and the final map) is done once for each gate, each result evaluated against
the log's relations. The run's outputs are those of the default gate.

    python scripts/refine_gates.py LOG RELATIONS --out DIR [--seed N] [--odometry none] \
        [--gates 0.3,0.2 0.3,0.4 ...]

A gate is ``metres,radians``: a scan whose climb ends further from its start keeps its start. The filter is
run once, so each gate's figure is exactly what a whole run with that gate gives. Runs at
``--linearUpdate 0.5 --angularUpdate 0.5``, as the accuracy bench does.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

DEFAULT_GATES = ("0.3,0.2", "0.3,0.1", "0.3,0.15", "0.3,0.3", "0.3,0.4", "0.3,0.6", "0.2,0.2", "0.5,0.2",
                 "0.5,0.5", "inf,inf")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log")
    ap.add_argument("relations")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--odometry", default="wheel")
    ap.add_argument("--gates", nargs="+", default=list(DEFAULT_GATES), help="metres,radians each")
    a = ap.parse_args(argv)
    gates = []
    for g in a.gates:
        try:
            xy, th = (float(v) for v in g.split(","))
        except ValueError:
            ap.error(f"--gates: {g!r} is not metres,radians")
        gates.append((xy, th))

    from rbpf.accuracy import evaluate, read_relations
    from rbpf.config import Config
    from rbpf.pipeline import RunJob

    relations = read_relations(a.relations)
    rows = []

    class GateJob(RunJob):
        def _refine(self, grids, upd, upd_scans, traj, st, gate=None):
            for g in gates:
                t0 = time.perf_counter()
                got = super()._refine(grids, upd, upd_scans, traj, st, gate=g)
                e = evaluate(st["stamps"], np.asarray(got), relations)
                r1, r2 = self.refinement["update_scans"], self.refinement["every_scan"]
                rows.append((g, e["trans_mean"], e["rot_mean"], r1["beyond_gate"], r2["beyond_gate"],
                             r2["moved_m"][2], r2["turned_rad"][2], time.perf_counter() - t0))
            return super()._refine(grids, upd, upd_scans, traj, st)

    cfg = Config(linearUpdate=0.5, angularUpdate=0.5, seed=a.seed, odometry=a.odometry)
    GateJob(a.log, a.out, cfg, progress=False).run()
    print(f"{a.log}, seed {a.seed}, odometry {a.odometry}")
    print("| gate (m, rad) | `trajectory.txt` | beyond the gate (updates + every scan) | largest accepted move |"
          " seconds |")
    print("|---|---|---|---|---|")
    for g, t, r, b1, b2, mm, mt, s in rows:
        print(f"| {g[0]:g}, {g[1]:g} | {t:.4f} m, {r:.3f} deg | {b1} + {b2} | {mm:.3f} m, {mt:.3f} rad | {s:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
