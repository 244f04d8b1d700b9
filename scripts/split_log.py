#!/usr/bin/env python3
"""A CARMEN log cut in two at a scan, for ``rbpf run --continue``: run the first part, continue with the
second, and compare with one run over the whole log.

    python scripts/split_log.py LOG --at-scan N FIRST SECOND

Scan N (counted as ``rbpf run`` reads them, in time order) is the second part's first. The cut is made in
time, not in file position (a log's lines need not be in time order): a line whose ipc timestamp (the third
field from the end) is before scan N's goes to the first part, the rest to the second; lines without one
(comments, and PARAM lines, whose timestamp is optional) go to both, so that each part reads alone.
"""

from __future__ import annotations

import argparse
import gzip
import sys


def _open(path, mode="rt"):
    return gzip.open(path, mode) if str(path).endswith(".gz") else open(path, mode)


def _stamp(tok):
    if len(tok) < 4 or tok[0] == "PARAM":
        return None
    try:
        return float(tok[-3])
    except ValueError:
        return None


def split(log, at_scan, first, second):
    """(lines written to ``first``, lines written to ``second``, the cut's timestamp)."""
    from rbpf.logs import open_log

    cut = None
    for k, scan in enumerate(open_log(log)):
        if k == at_scan:
            cut = float(scan.stamp)
            break
    if cut is None:
        raise SystemExit(f"{log}: fewer than {at_scan + 1} scans")
    counts = [0, 0]
    with _open(log) as f, _open(first, "wt") as a, _open(second, "wt") as b:
        for line in f:
            t = _stamp(line.split())
            if t is None or t < cut:
                a.write(line)
                counts[0] += 1
            if t is None or t >= cut:
                b.write(line)
                counts[1] += 1
    return counts[0], counts[1], cut


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("log")
    p.add_argument("--at-scan", type=int, required=True, metavar="N", help="the second part's first scan")
    p.add_argument("first")
    p.add_argument("second")
    a = p.parse_args(argv)
    n1, n2, cut = split(a.log, a.at_scan, a.first, a.second)
    print(f"{a.first}: {n1} lines, {a.second}: {n2} lines (cut at {cut:.6f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
