#!/usr/bin/env python3
"""A relations file (Kuemmerle et al. 2009 format) from a corrected log, for logs that have no published
relations but a corrected version (mit-csail: ``csail.corrected.log``).

    python scripts/relations_from_corrected.py RAW_LOG CORRECTED_LOG --out F [--gaps 1 2]

A corrected log holds a subset of the raw log's scans with corrected poses, and its timestamps may be
printed too coarsely to find the scans by (csail's read "1.13486e+09"). Each corrected scan is therefore
found in the raw log by its range readings (the first raw scan after the previous match with the same
readings), and the relation between corrected scans i and i + gap is written with the raw scans' timestamps,
as ``rbpf eval`` matches them against a trajectory. The corrected poses are the robot poses of the laser
lines (FLASER: odom_x odom_y odom_theta; ROBOTLASER1: robot_x robot_y robot_theta).

This is a weaker reference than the benchmark's relations, which were made by hand from aligned scan pairs:
the corrected log is itself one SLAM system's estimate, so its own errors count as the evaluated run's.
"""

from __future__ import annotations

import argparse
import gzip
import sys

import numpy as np


def _open(path):
    return gzip.open(path, "rt") if str(path).endswith(".gz") else open(path)


def corrected_scans(path):
    """(ranges as float32, robot pose) of each laser line of a corrected log."""
    out = []
    with _open(path) as f:
        for lineno, line in enumerate(f, 1):
            tok = line.split()
            if not tok or tok[0] not in ("FLASER", "ROBOTLASER1"):
                continue
            try:
                if tok[0] == "FLASER":
                    n = int(tok[1])
                    ranges = tok[2:2 + n]
                    pose = tok[5 + n:8 + n]
                else:
                    n = int(tok[8])
                    m = int(tok[9 + n])
                    ranges = tok[9:9 + n]
                    p0 = 10 + n + m + 3
                    pose = tok[p0:p0 + 3]
                r = np.array([float(v) for v in ranges], dtype=np.float32)
                p = np.array([float(v) for v in pose])
            except (ValueError, IndexError):
                sys.exit(f"{path}:{lineno}: {tok[0]}: a range or pose field is missing or not a number")
            if r.shape[0] != n or p.shape[0] != 3:
                sys.exit(f"{path}:{lineno}: {tok[0]}: truncated line")
            out.append((r, p))
    return out


def match_scans(raw_scans, corrected):
    """Indices into ``raw_scans`` (objects with ``ranges``) of the corrected scans, in order; -1 where none."""
    where = {}
    for i, s in enumerate(raw_scans):
        where.setdefault(np.asarray(s.ranges, dtype=np.float32).tobytes(), []).append(i)
    idx, last = [], -1
    for r, _ in corrected:
        cand = [i for i in where.get(r.tobytes(), []) if i > last]
        if cand:
            last = cand[0]
            idx.append(last)
        else:
            idx.append(-1)
    return idx


def relations(raw_scans, corrected, gaps=(1,)):
    """Lines ``t1 t2 x y 0 0 0 yaw`` between the matched corrected scans ``gap`` apart."""
    from rbpf.poses import relative

    idx = match_scans(raw_scans, corrected)
    found = [(i, p) for i, (_, p) in zip(idx, corrected) if i >= 0]
    lines = []
    for gap in gaps:
        for k in range(len(found) - gap):
            (i, a), (j, b) = found[k], found[k + gap]
            d = relative(a, b)
            lines.append(f"{raw_scans[i].stamp_str} {raw_scans[j].stamp_str} {d[0]:.6f} {d[1]:.6f} "
                         f"0.000000 0.000000 0.000000 {d[2]:.6f}\n")
    return lines, len(found)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("raw", help="the raw log the trajectories are computed from")
    ap.add_argument("corrected", help="the corrected log (a subset of the raw scans, corrected poses)")
    ap.add_argument("--out", required=True, help="relations file to write")
    ap.add_argument("--gaps", type=int, nargs="+", default=[1],
                    help="relations between corrected scans this many apart (default 1: consecutive)")
    args = ap.parse_args(argv)
    from rbpf.errors import InputError
    from rbpf.logs import open_log
    from rbpf.outputs import write_text

    try:
        raw = list(open_log(args.raw))
    except InputError as e:
        sys.exit(str(e))
    corrected = corrected_scans(args.corrected)
    lines, found = relations(raw, corrected, args.gaps)
    if not lines:
        sys.exit(f"{args.corrected}: none of its {len(corrected)} scans found in {args.raw}")
    write_text(args.out, "".join(lines))
    print(f"{found} of {len(corrected)} corrected scans found in the raw log's {len(raw)}; {len(lines)} relations "
          f"-> {args.out}")


if __name__ == "__main__":
    main()
