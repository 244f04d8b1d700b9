"""The inverse and the forward model's maps of simulated worlds with exact poses: wall precision and recall
(one cell of tolerance), the share of hits' end points in occupied cells and the beams' log-likelihood under
each map, as a markdown table (`python scripts/bench.py worlds --record` puts it in docs/benchmarks.md).

    python scripts/forward_worlds.py [--out DIR] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from rbpf.cli import main
from rbpf.sim import SimConfig, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from helpers import precision_recall  # noqa: E402  (the tests' wall figures, the same as the suite's)

WORLDS = {
    "ring, walls on cell edges, 181 beams": SimConfig(seed=4, loops=1, odom_noise=False),
    "ring, walls off the grid": SimConfig(seed=5, loops=1, odom_noise=False, offset=(0.013, 0.027)),
    "ring, 1441 beams over 360 deg": SimConfig(seed=8, loops=1, odom_noise=False, beams=1441, fov_deg=360.0,
                                                offset=(0.021, 0.017)),
    "hall, 541 beams over 270 deg, 8 m": SimConfig(seed=6, loops=1, odom_noise=False, world="hall", beams=541,
                                                  fov_deg=270.0, max_range=8.0, offset=(0.02, 0.031)),
    "plain corridors": SimConfig(seed=7, loops=1, odom_noise=False, world="corridor", offset=(0.011, 0.009)),
    "partitions (thin walls, both sides)": SimConfig(seed=9, loops=1, odom_noise=False, world="partitions",
                                                     offset=(0.013, 0.021)),
    "partitions, 3 cm range noise": SimConfig(seed=10, loops=1, odom_noise=False, world="partitions",
                                              range_noise=0.03, offset=(0.013, 0.021)),
    "partitions, 541 beams over 270 deg, 8 m": SimConfig(seed=11, loops=1, odom_noise=False, world="partitions",
                                                        beams=541, fov_deg=270.0, max_range=8.0,
                                                        offset=(0.031, 0.007)),
    "partitions, 1441 beams over 360 deg": SimConfig(seed=12, loops=1, odom_noise=False, world="partitions",
                                                    beams=1441, fov_deg=360.0, offset=(0.007, 0.033)),
}


HEADER = ["world (exact poses, 1 % dropouts)", "inverse: precision / recall", "forward: precision / recall",
          "end points in occupied cells: inverse / forward", "log-likelihood: inverse / forward",
          "fitted p_return, sigma", "forward map's time"]


def run(name, sc, root: Path) -> list:
    """The row of world ``name``: its log simulated under ``root``, then both maps from the exact poses."""
    d = root / "".join(ch if ch.isalnum() else "_" for ch in name)
    simulate(d, sc)
    cells = []
    for model in ("inverse", "forward"):
        out = d / model
        main(["map", str(d / "sim.clf"), "--out", str(out), "--poses", str(d / "ground_truth.txt"), "--quiet",
              "--model", model])
        p, r = precision_recall(out / "map.yaml", d)
        cells.append(f"{p:.3f} / {r:.3f}")
    f = json.loads((d / "forward" / "metrics.json").read_text())["forward_model"]
    inv, fwd = f["inverse_map"], f["forward_map"]
    return [name, *cells, f"{inv['endpoints_on_occupied']:.3f} / {fwd['endpoints_on_occupied']:.3f}",
            f"{inv['loglik']:.0f} / {fwd['loglik']:.0f}",
            f"{f['beam_model']['p_return']:.3f}, {f['beam_model']['sigma_m'] * 100:.1f} cm", f"{f['seconds']:.1f} s"]


def cli(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="keep the logs and maps here (default: a temporary folder)")
    ap.add_argument("--only", nargs="*", help="worlds whose name contains one of these")
    a = ap.parse_args(argv)
    print("| " + " | ".join(HEADER) + " |")
    print("|" + "---|" * len(HEADER))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(a.out) if a.out else Path(tmp)
        os.makedirs(root, exist_ok=True)
        for name, sc in WORLDS.items():
            if a.only and not any(o in name for o in a.only):
                continue
            print("| " + " | ".join(run(name, sc, root)) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(cli())
