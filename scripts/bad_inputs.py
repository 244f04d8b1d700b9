#!/usr/bin/env python3
"""Every kind of bad input rbpf is tested against, run through the CLI: prints a Markdown table of each case's
exit code and its one line on stderr, without and with --skip-bad-lines.

    python scripts/bad_inputs.py

The damaged logs are the bundled sample's first 300 lines with one line damaged as named (its first laser
line, or an odometry line in its place; made in a temporary folder). The tests assert the same behaviour case by case (tests/test_carmen.py, tests/test_cli.py,
tests/test_fuzz.py); this script shows what a user sees.
"""

from __future__ import annotations

import gzip
import os
import subprocess
import sys
import tempfile


def _cases(tmp: str) -> list:
    from rbpf.prepare import sample_log_path

    with gzip.open(sample_log_path(), "rt") as f:
        lines = f.read().splitlines(True)
    las = next(i for i, ln in enumerate(lines) if ln.startswith("FLASER"))
    head = "".join(lines[:las])
    rest = "".join(lines[las + 1:las + 300])      # good lines after the damaged one, to read on with
    tok = lines[las].split()
    odom = next(ln for ln in lines if ln.startswith("ODOM")).split()

    def put(name, data):
        p = os.path.join(tmp, name)
        with open(p, "wb") as f:
            f.write(data if isinstance(data, bytes) else data.encode())
        return p

    def laser(t):
        return head + " ".join(t) + "\n" + rest

    count = list(tok)
    count[1] = str(int(tok[1]) + 5)
    nonnum = list(tok)
    nonnum[4] = "1.2.3"
    nan_odom, inf_odom = list(odom), list(odom)
    nan_odom[1], inf_odom[2] = "nan", "inf"
    gz = gzip.compress("".join(lines).encode())
    os.makedirs(os.path.join(tmp, "adir"), exist_ok=True)
    put("a_file", "x")
    return [
        ("truncated laser line", [put("trunc.clf", head + lines[las][:len(lines[las]) // 2] + "\n" + rest)]),
        ("missing fields", [put("missing.clf", laser(tok[:-4]))]),
        ("extra fields", [put("extra.clf", laser(tok + ["1", "2", "3"]))]),
        ("beam count disagreeing with the readings", [put("count.clf", laser(count))]),
        ("non-numeric token", [put("nonnum.clf", laser(nonnum))]),
        ("NaN in a pose", [put("nan.clf", head + " ".join(nan_odom) + "\n" + rest)]),
        ("inf in a pose", [put("inf.clf", head + " ".join(inf_odom) + "\n" + rest)]),
        ("bytes that are not UTF-8",
         [put("utf.clf", (head + "ODOM 1 2 3 \xff\xfe 0 0 1.0 h 1.0\n" + rest).encode("latin-1"))]),
        ("gzip file cut short", [put("cut.clf.gz", gz[:len(gz) // 2])]),
        ("empty file", [put("empty.clf", "")]),
        ("no laser messages (odometry only)", [put("odom_only.clf", "".join(ln for ln in lines[:200]
                                                                             if ln.startswith("ODOM")))]),
        ("missing file", [os.path.join(tmp, "nope.clf")]),
        ("a directory", [os.path.join(tmp, "adir")]),
        ("unknown config key", ["--config", put("bad.toml", "particles = 30\nlinearUpdat = 0.5\n")]),
        ("bad option value", ["--particles", "zero"]),
        ("output folder that cannot be made", ["--out", os.path.join(tmp, "a_file", "sub")]),
    ]


def _run(args, tmp):
    out = [] if "--out" in args else ["--out", os.path.join(tmp, "out")]
    p = subprocess.run([sys.executable, "-m", "rbpf", "run", *args, *out, "--particles", "2"]
                       if "--particles" not in args else [sys.executable, "-m", "rbpf", "run", *args, *out],
                       capture_output=True, text=True)
    err = [ln for ln in p.stderr.splitlines() if ln.strip()]
    last = err[-1].replace(tmp + os.sep, "") if err else ""
    return p.returncode, last, len(err)


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        print("| case | exit, stderr | with --skip-bad-lines |")
        print("|---|---|---|")
        for name, args in _cases(tmp):
            rc, line, n = _run(args, tmp)
            more = f" ({n} lines: argparse's usage first)" if n > 1 else ""
            skip = ""
            if not args[0].startswith("--"):
                rc2, line2, _ = _run(args + ["--skip-bad-lines"], tmp)
                skip = f"{rc2}: `{line2}`" if line2 else f"{rc2}"
            print(f"| {name} | {rc}: `{line}`{more} | {skip} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
