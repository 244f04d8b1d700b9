#!/usr/bin/env python3
"""The one way rbpf's speed is measured: `rbpf run` on a log for a list of particle counts.

Each run is a fresh subprocess (so peak RSS is its own) with a warm numba cache; the JIT compile time is
measured separately as (cold-cache wall - warm-cache wall) of one small run. Prints a table and, with
--json, writes all figures. "maps MB" is the particles' tiles at their peak (tiles in use x bytes a tile);
the rest of the peak RSS is the interpreter, numba, the log's scans and the outputs.

    python scripts/bench.py ../shared/datasets/intel/intel.clf --particles 1 10 30 100 300 \
        --relations ../shared/datasets/intel/intel.relations --linearUpdate 0.5 --angularUpdate 0.5

--set KEY=VALUE changes a configuration key in every run; --variant KEY=VALUE[,KEY=VALUE...] (repeatable)
runs every particle count once per variant, one after the other, so that variants are compared within one
run of the machine (its speed drifts by up to 1.6x over an hour):

    python scripts/bench.py LOG --particles 30 --variant particles=30 --variant particles=100
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

CHILD = r"""
import json, os, resource, sys, time
t0 = time.perf_counter(); c0 = time.process_time()
from rbpf.config import Config
from rbpf.pipeline import RunJob
args = json.loads(sys.argv[1])
cfg = Config.from_dict(args["config"], "bench")
t_import = time.perf_counter() - t0
m = RunJob(args["log"], args["out"], cfg, progress=False, release_compiler_pages=True).run()   # as rbpf run
out = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "import_s": t_import,
       "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
       "scans": m["scans"], "updates": m["updates"], "resamplings": m["resamplings"],
       "stages_s": m["stages_s"], "maps_mb_peak": m["maps_mb_peak"], "log_duration_s": None}
if args.get("relations"):
    from rbpf.accuracy import evaluate_files
    out["eval"] = evaluate_files(os.path.join(args["out"], "trajectory.txt"), args["relations"])
from rbpf.logs import open_log
first = last = None
for s in open_log(args["log"]):
    first = s.stamp if first is None else first
    last = s.stamp
out["log_duration_s"] = last - first
print("BENCH " + json.dumps(out))
"""


def _log_head(src, dst, scans):
    """The lines of log ``src`` up to its ``scans``-th laser line, written to ``dst``."""
    import gzip

    opener = gzip.open if src.endswith(".gz") else open
    n = 0
    with opener(src, "rt") as f, open(dst, "w") as g:
        for line in f:
            g.write(line)
            if line.startswith(("FLASER", "ROBOTLASER1", "RAWLASER1")):
                n += 1
                if n >= scans:
                    break


def run_child(log, out, config, relations=None, env=None):
    arg = json.dumps({"log": log, "out": out, "config": config, "relations": relations})
    p = subprocess.run([sys.executable, "-c", CHILD, arg], capture_output=True, text=True, env=env)
    if p.returncode != 0:
        sys.stderr.write(p.stderr)
        raise SystemExit(f"bench: run failed ({p.returncode})")
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("BENCH ")][-1]
    return json.loads(line[6:])


HEADER = (f"{'variant':<28} {'N':>4} {'wall s':>8} {'cpu s':>8} {'RSS MB':>8} {'maps MB':>8} {'updates':>8} {'RTF':>6} {'ms/upd':>7} "
          f"{'motion':>6} {'match':>6} {'prop':>6} {'wts':>6} {'map':>6} {'resmp':>6} {'out':>6} {'err m':>7} {'err deg':>7}")


def _row(r) -> str:
    st = r["stages_s"]
    e = r.get("eval", {})
    return (f"{r.get('variant', ''):<28.28} {r['particles']:>4} {r['wall_s']:>8.1f} {r['cpu_s']:>8.1f} {r['peak_rss_mb']:>8.0f} "
            f"{r.get('maps_mb_peak', float('nan')):>8.0f} {r['updates']:>8} {r['log_duration_s'] / r['wall_s']:>6.1f} "
            f"{1000 * r['wall_s'] / max(r['updates'], 1):>7.1f} {st.get('motion', 0):>6.1f} {st.get('matching', 0):>6.1f} "
            f"{st.get('proposal', 0):>6.1f} {st.get('weights', 0):>6.1f} {st.get('mapping', 0):>6.1f} "
            f"{st.get('resampling', 0):>6.1f} "
            f"{st.get('outputs', 0):>6.1f} {e.get('trans_mean', float('nan')):>7.4f} "
            f"{e.get('rot_mean', float('nan')):>7.3f}")


def _assignments(items) -> dict:
    out = {}
    for it in items:
        key, sep, value = it.partition("=")
        if not sep or not key:
            raise SystemExit(f"bench: expected KEY=VALUE, got {it!r}")
        out[key.strip()] = value.strip()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log")
    ap.add_argument("--particles", type=int, nargs="+", default=[1, 10, 30])
    ap.add_argument("--relations")
    ap.add_argument("--linearUpdate", type=float, default=0.5)
    ap.add_argument("--angularUpdate", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-compile", action="store_true", help="skip the cold/warm JIT measurement")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a configuration key")
    ap.add_argument("--variant", action="append", default=[], metavar="KEY=VALUE[,...]",
                    help="run each particle count once per variant")
    a = ap.parse_args(argv)
    base = {"linearUpdate": a.linearUpdate, "angularUpdate": a.angularUpdate, "seed": a.seed}
    base.update(_assignments(a.set))
    variants = [(v, _assignments(v.split(","))) for v in a.variant] or [("", {})]
    rows = []
    result = {"log": a.log, "config": base, "runs": rows}
    with tempfile.TemporaryDirectory() as tmp:
        if not a.no_compile:
            from rbpf.prepare import sample_log_path

            cold_env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(tmp, "numba-cold"))
            small = {"particles": 1, **base}
            cold = run_child(sample_log_path(), os.path.join(tmp, "cold"), small, env=cold_env)
            warm = run_child(sample_log_path(), os.path.join(tmp, "warm"), small, env=cold_env)
            # the start-up cost with a warm cache: a whole `rbpf run` process on the sample's first scans
            head = os.path.join(tmp, "head.clf")
            _log_head(sample_log_path(), head, 20)
            t = time.perf_counter()
            tiny = run_child(head, os.path.join(tmp, "tiny"), small, env=cold_env)
            start = time.perf_counter() - t
            result["jit"] = {"cold_wall_s": cold["wall_s"], "warm_wall_s": warm["wall_s"],
                             "compile_s": cold["wall_s"] - warm["wall_s"], "warm_import_s": warm["import_s"],
                             "warm_start_s": start, "warm_start_scans": tiny["scans"]}
            print(f"JIT: cold-cache run {cold['wall_s']:.1f} s, warm {warm['wall_s']:.1f} s -> compile "
                  f"{cold['wall_s'] - warm['wall_s']:.1f} s; warm start: imports {warm['import_s']:.2f} s, a whole "
                  f"`rbpf run` process on {tiny['scans']} scans {start:.2f} s")
        run_child(a.log, os.path.join(tmp, "warmup"), {"particles": 1, **base})  # fill the cache for this log
        print(HEADER, flush=True)
        for n in a.particles:
            for i, (label, extra) in enumerate(variants):
                r = run_child(a.log, os.path.join(tmp, f"p{n}-{i}"), {"particles": n, **base, **extra}, a.relations)
                r["particles"] = n
                r["variant"] = label
                rows.append(r)
                print(_row(r), flush=True)          # each row as it is measured; a long run loses nothing
                if a.json:
                    with open(a.json, "w") as f:
                        json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
