#!/usr/bin/env python3
"""rbpf's measurements, and docs/benchmarks.md made from them.

Each job runs whole `rbpf` processes (so peak memory and CPU time are their own) and, with --record, keeps
its table in docs/bench/JOB.json with the date, the commit, the machine and the command that made it;
`render` writes docs/benchmarks.md from every recorded table (each job with --record renders it too).

    python scripts/bench.py accuracy --record [--only intel fr079 killian ...] [--seeds 0 1 2]
    python scripts/bench.py speed --record [LOG] [--particles 30 300]
    python scripts/bench.py worlds --record
    python scripts/bench.py simruns --record [--seeds 0 1 2]
    python scripts/bench.py memory --record [--only intel killian ...]
    python scripts/bench.py render

The public logs are read from ../shared/datasets (or --datasets DIR). `speed` alone can compare
configurations within one run of the machine (its speed drifts between hours), without --record:

    python scripts/bench.py speed LOG --particles 30 --variant mapModel=forward --variant mapModel=inverse
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
RECORDS = DOCS / "bench"
UPDATES = ["--linearUpdate", "0.5", "--angularUpdate", "0.5"]

# the accuracy job's logs: (log, relations, seeds); a relations file None is made from the corrected log
LOGS = {
    "intel": ("intel/intel.clf", "intel/intel.relations", range(7), []),
    "intel-inverse": ("intel/intel.clf", "intel/intel.relations", range(7), ["--mapModel", "inverse"]),
    "fr079": ("fr079/fr079.clf", "fr079/fr079.relations", range(3), []),
    "csail": ("csail/mit-csail.clf", None, range(1), []),
    "killian": ("killian/mit-killian.clf.gz", "killian/mit-killian.relations", range(3), []),
    "intel-none": ("intel/intel.clf", "intel/intel.relations", range(3), ["--odometry", "none"]),
    "fr079-none": ("fr079/fr079.clf", "fr079/fr079.relations", range(3), ["--odometry", "none"]),
    "csail-none": ("csail/mit-csail.clf", None, range(3), ["--odometry", "none"]),
}
LOG_TITLES = {
    "intel": "Intel", "intel-inverse": "Intel, `--mapModel inverse`", "fr079": "fr079",
    "csail": "mit-csail (relations from its corrected log)", "killian": "MIT Killian Court",
    "intel-none": "Intel, `--odometry none`", "fr079-none": "fr079, `--odometry none`",
    "csail-none": "mit-csail, `--odometry none`",
}

# the text of each section of docs/benchmarks.md, before its table
INTRO = {
    "accuracy": (
        "The error of `trajectory.txt` (the corrected trajectory) and `trajectory.online.txt` (the filter's own "
        "best path) against each log's relations (Kümmerle et al. 2009: the mean translational and rotational "
        "error of all relations), 30 particles at the defaults with `--linearUpdate 0.5 --angularUpdate 0.5`, one "
        "whole process a run, one run after the other. mit-csail has no benchmark relations: they are made from "
        "its corrected log (`scripts/relations_from_corrected.py`, consecutive corrected scans about 1 m apart), "
        "a weaker reference. Published figures for comparison: GMapping-style RBPF on Killian 0.122 m, "
        "Cartographer 0.0395 m; GMapping's on fr079 0.061 m."),
    "speed": (
        "`rbpf run` on one log for each particle count, one whole process each with a warm kernel cache, and "
        "the kernels' compile time as the cold-cache run of the bundled sample minus its warm run. The stages "
        "are the CPU-bound parts of the filter (seconds of wall time inside the process); *maps* is the "
        "particles' tiles at their peak."),
    "worlds": (
        "Simulated worlds with exact poses (`scripts/forward_worlds.py`): the known-pose map from the inverse "
        "and from the forward sensor model, the walls found within one cell of the truth (precision / recall), "
        "the share of hits' end points in occupied cells, and the log-likelihood of all beams under each map "
        "(the fitted beam model)."),
    "simruns": (
        "The filter at the defaults (no option but the seed) on simulated logs, against the simulator's truth "
        "(`scripts/sim_runs.py`): the final map's walls within one and two cells of the true ones (precision / "
        "recall), each path's distance from the true poses, the error on the simulator's relations, the ranges "
        "the run took from the log, peak memory and wall time. The logger is one like a real ROBOTLASER1 log "
        "whose max_range field (81.9 m) and no-return codes (81.83, 81.91 m) lie far beyond its real readings; "
        "its twin drives the same world and path with a plain 30 m laser."),
    "memory": (
        "Where the memory of one `rbpf run` goes (30 particles, `--linearUpdate 0.5 --angularUpdate 0.5 --seed 0`, "
        "one whole process a log): metrics.json's `memory`, the process's resident set at the end of each stage "
        "and its peak so far (the stage whose row first shows a peak is where it was reached), beside the bytes "
        "the run's own structures hold then: the particles' tile pool (allocated, and in use at the filter's "
        "end), the scans kept for the final map, the path tree, the online loop closer's submaps and points; the "
        "final map's cells and the forward model's rays. The first row is the process before the filter: "
        "Python, numpy, scipy, numba and the loaded kernels."),
}
ORDER = ("accuracy", "speed", "memory", "worlds", "simruns")
STARTED_ON = "unknown"


# ---- processes ---------------------------------------------------------------------------------------
def measure(cmd, env=None) -> dict:
    """Run ``cmd``; its wall time, CPU time (user + system) and peak resident memory. A failure stops the
    job with the process's own error."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, text=True)
    err = p.stderr.read()
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.stderr.write(err)
        raise SystemExit(f"bench: {shlex.join(cmd)} failed ({p.returncode})")
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "peak_mb": ru.ru_maxrss / 1024.0}


def rbpf(*args) -> list:
    return [sys.executable, "-m", "rbpf.cli", *map(str, args)]   # the rbpf command of this interpreter


def machine() -> dict:
    model = ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
        mem = next(int(ln.split()[1]) for ln in open("/proc/meminfo") if ln.startswith("MemTotal"))
    except (OSError, StopIteration):
        mem = 0
    import numba
    import numpy

    return {"cpu": model or platform.processor(), "cores": os.cpu_count(), "memory_gib": round(mem / 2**20, 1),
            "system": f"{platform.system()} {platform.release()}", "python": platform.python_version(),
            "numpy": numpy.__version__, "numba": numba.__version__}


def commit() -> str:
    def git(*a):
        return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True).stdout.strip()

    head = git("rev-parse", "--short=10", "HEAD") or "unknown"
    dirty = git("status", "--porcelain", "--untracked-files=no", "--", "rbpf", "scanmatch")
    return head + ("+local changes" if dirty else "")


def record(job: str, command, tables, notes=()) -> None:
    """Keep a job's tables (lists of rows, the first the header) with where and when they were measured, and
    render docs/benchmarks.md again."""
    RECORDS.mkdir(parents=True, exist_ok=True)
    doc = {"job": job, "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
           "commit": STARTED_ON, "machine": machine(), "command": command, "tables": tables, "notes": list(notes)}
    tmp = RECORDS / f".{job}.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    os.replace(tmp, RECORDS / f"{job}.json")
    render()


def _section(d) -> list:
    m = d["machine"]
    out = [f"Measured {d['date']} on commit {d['commit']}; {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB, "
           f"{m['system']}, Python {m['python']}, numba {m['numba']}. Command: `{d['command']}`.", ""]
    for t in d["tables"]:
        if t.get("title"):
            out += [f"**{t['title']}**", ""]
        out.append("| " + " | ".join(t["rows"][0]) + " |")
        out.append("|" + "---|" * len(t["rows"][0]))
        out += ["| " + " | ".join(map(str, r)) + " |" for r in t["rows"][1:]]
        out.append("")
    return out + ([*d["notes"], ""] if d["notes"] else [])


def render() -> Path:
    out = ["# Measured figures", "",
           "Made by `python scripts/bench.py render` from the tables the bench jobs recorded in `docs/bench/`; "
           "each table says when, on which commit and machine, and with which command it was measured. Why "
           "each default is what it is: [design.md](design.md).", ""]
    for job in ORDER:
        names = [f"accuracy-{k}" for k in LOGS] if job == "accuracy" else [job]
        docs = [json.loads((RECORDS / f"{n}.json").read_text()) for n in names if (RECORDS / f"{n}.json").exists()]
        if not docs:
            continue
        out += [f"## {job.capitalize()}", "", INTRO.get(job, ""), ""]
        for d in docs:
            out += _section(d)
    text = "\n".join(out).rstrip() + "\n"
    tmp = DOCS / ".benchmarks.md.tmp"
    tmp.write_text(text)
    os.replace(tmp, DOCS / "benchmarks.md")
    return DOCS / "benchmarks.md"


# ---- accuracy ----------------------------------------------------------------------------------------
def _err(e) -> str:
    return f"{e['trans_mean']:.4f} m, {e['rot_mean']:.3f} deg"


def _back_end(metrics) -> str:
    """How far the loop closure after the filter moved the path (metrics.json ``loop_closure``)."""
    lc = metrics.get("loop_closure") or {}
    if "max_correction_m" not in lc:
        return "off"
    return f"{lc.get('closures', 0)} closures, moved {lc['max_correction_m']:.3f} m"


def _refined(metrics) -> str:
    """What the refinement's every-scan round did (metrics.json ``refinement``): scans its gate refused, and
    the largest turn it accepted."""
    r = (metrics.get("refinement") or {}).get("every_scan")
    if not r:
        return "off"
    return f"{r['beyond_gate']} of {r['scans']} beyond the gate; turned up to {r['turned_rad'][2]:.3f} rad"


def accuracy(a) -> int:
    """Each log's runs, one table (and one record, ``accuracy-LOG``) a log."""
    from rbpf.accuracy import evaluate_files

    data = ROOT / a.datasets
    head = ["seed", "`trajectory.txt`", "`trajectory.online.txt`", "wall", "CPU", "peak memory", "final map",
            "back end", "refinement"]
    with tempfile.TemporaryDirectory() as tmp:
        for name, (log, relations, seeds, extra) in LOGS.items():
            if a.only and name not in a.only:
                continue
            if not (data / log).exists():
                print(f"bench: {data / log} is absent; {name} skipped", file=sys.stderr)
                continue
            if relations is None:          # mit-csail: relations from its corrected log
                relations = os.path.join(tmp, f"{name}.relations")
                subprocess.run([sys.executable, str(ROOT / "scripts" / "relations_from_corrected.py"),
                                str(data / log), str(data / "csail" / "csail.corrected.log"), "--out", relations],
                               check=True, capture_output=True)
            else:
                relations = str(data / relations)
            rows, errs = [head], []
            for seed in (a.seeds if a.seeds is not None else seeds):
                out = os.path.join(tmp, f"{name}-{seed}")
                r = measure(rbpf("run", data / log, "--out", out, *UPDATES, "--seed", seed, "--quiet", *extra))
                e = evaluate_files(os.path.join(out, "trajectory.txt"), relations)
                o = evaluate_files(os.path.join(out, "trajectory.online.txt"), relations)
                metrics = json.loads(Path(out, "metrics.json").read_text())
                fm = metrics.get("forward_model") or {}
                fmap = f"forward model, {fm['seconds']:.1f} s" if fm else "inverse model"
                rows.append([seed, _err(e), _err(o), f"{r['wall_s']:.0f} s", f"{r['cpu_s']:.0f} s",
                             f"{r['peak_mb']:.0f} MB", fmap, _back_end(metrics), _refined(metrics)])
                errs.append((e["trans_mean"], e["rot_mean"], o["trans_mean"]))
                print(name, " | ".join(map(str, rows[-1])), flush=True)
            if a.record and errs:
                n = len(errs)
                rows.append([f"mean of {n}", f"**{sum(x[0] for x in errs) / n:.4f} m**, "
                             f"{sum(x[1] for x in errs) / n:.3f} deg", f"{sum(x[2] for x in errs) / n:.4f} m",
                             "", "", "", "", "", ""])
                cmd = f"python scripts/bench.py accuracy --record --only {name}" + \
                      (" --seeds " + " ".join(map(str, a.seeds)) if a.seeds is not None else "")
                run = " ".join(["rbpf run", log, "--out DIR", *UPDATES, "--seed N", *extra])
                note = f"Each run: `{run}`, then `rbpf eval DIR/trajectory.txt RELATIONS` (logs in `{a.datasets}`)."
                record(f"accuracy-{name}", cmd, [{"title": LOG_TITLES[name], "rows": rows}], [note])
    return 0


# ---- speed -------------------------------------------------------------------------------------------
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
       "stages_s": m["stages_s"], "maps_mb_peak": m["maps_mb_peak"], "memory": m.get("memory")}
if args.get("relations"):
    from rbpf.accuracy import evaluate_files
    out["eval"] = evaluate_files(os.path.join(args["out"], "trajectory.txt"), args["relations"])
print("BENCH " + json.dumps(out))
"""
STAGES = ("matching", "proposal", "mapping", "resampling", "final_map", "refine", "loops_online", "outputs")


def run_child(log, out, config, relations=None, env=None):
    arg = json.dumps({"log": str(log), "out": out, "config": config, "relations": relations})
    p = subprocess.run([sys.executable, "-c", CHILD, arg], capture_output=True, text=True, env=env)
    if p.returncode != 0:
        sys.stderr.write(p.stderr)
        raise SystemExit(f"bench: run failed ({p.returncode})")
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("BENCH ")][-1]
    return json.loads(line[6:])


def _log_head(src, dst, scans):
    """The lines of log ``src`` up to its ``scans``-th laser line, written to ``dst``."""
    import gzip

    opener = gzip.open if str(src).endswith(".gz") else open
    n = 0
    with opener(src, "rt") as f, open(dst, "w") as g:
        for line in f:
            g.write(line)
            if line.startswith(("FLASER", "ROBOTLASER1", "RAWLASER1")):
                n += 1
                if n >= scans:
                    break


def _assignments(items) -> dict:
    out = {}
    for it in items:
        key, sep, value = it.partition("=")
        if not sep or not key:
            raise SystemExit(f"bench: expected KEY=VALUE, got {it!r}")
        out[key.strip()] = value.strip()
    return out


def _compile_time(tmp, base) -> dict:
    from rbpf.prepare import sample_log_path

    env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(tmp, "numba-cold"))
    small = {"particles": 1, **base}
    cold = run_child(sample_log_path(), os.path.join(tmp, "cold"), small, env=env)
    warm = run_child(sample_log_path(), os.path.join(tmp, "warm"), small, env=env)
    head = os.path.join(tmp, "head.clf")
    _log_head(sample_log_path(), head, 20)
    t = time.perf_counter()
    tiny = run_child(head, os.path.join(tmp, "tiny"), small, env=env)
    return {"cold_s": cold["wall_s"], "warm_s": warm["wall_s"], "compile_s": cold["wall_s"] - warm["wall_s"],
            "import_s": warm["import_s"], "start_s": time.perf_counter() - t, "start_scans": tiny["scans"]}


def speed(a) -> int:
    data = ROOT / a.datasets
    log = Path(a.log) if a.log else data / "intel" / "intel.clf"
    relations = a.relations or (str(data / "intel" / "intel.relations") if not a.log else None)
    if not log.exists():
        raise SystemExit(f"bench: {log}: no such log")
    base = {"linearUpdate": 0.5, "angularUpdate": 0.5, "seed": a.seed, **_assignments(a.set)}
    variants = [(v, _assignments(v.split(","))) for v in a.variant] or [("", {})]
    head = ["variant", "particles", "wall", "CPU", "peak memory", "maps", "updates", "ms / update",
            *STAGES, "error"]
    rows, runs, jit = [head], [], None
    with tempfile.TemporaryDirectory() as tmp:
        if not a.no_compile:
            jit = _compile_time(tmp, base)
            print(f"compile {jit['compile_s']:.1f} s (cold {jit['cold_s']:.1f} s, warm {jit['warm_s']:.1f} s); "
                  f"a warm start on {jit['start_scans']} scans {jit['start_s']:.2f} s", flush=True)
        warm = log                                             # the cache for this log: its first scans
        if log.suffix in (".clf", ".log", ".gz"):
            warm = os.path.join(tmp, "head.clf")
            _log_head(log, warm, 300)
        run_child(warm, os.path.join(tmp, "warmup"), {"particles": 2, **base})
        print(" | ".join(head), flush=True)
        for n in a.particles:
            for i, (label, extra) in enumerate(variants):
                r = run_child(log, os.path.join(tmp, f"p{n}-{i}"), {"particles": n, **base, **extra}, relations)
                st, e = r["stages_s"], r.get("eval")
                rows.append([label or "defaults", n, f"{r['wall_s']:.1f} s", f"{r['cpu_s']:.1f} s",
                             f"{r['peak_rss_mb']:.0f} MB", f"{r['maps_mb_peak']:.0f} MB", r["updates"],
                             f"{1000 * r['wall_s'] / max(r['updates'], 1):.1f}",
                             *(f"{st.get(s, 0.0):.1f}" for s in STAGES), _err(e) if e else ""])
                runs.append({**r, "particles": n, "variant": label})
                print(" | ".join(map(str, rows[-1])), flush=True)
                if a.json:
                    Path(a.json).write_text(json.dumps({"log": str(log), "config": base, "jit": jit, "runs": runs},
                                                       indent=1))
    if a.record:
        cmd = "python scripts/bench.py speed --record" + (f" {a.log}" if a.log else "") + \
              " --particles " + " ".join(map(str, a.particles))
        notes = [f"Log: `{log.name}`, `{' '.join(UPDATES)} --seed {a.seed}`."]
        if jit:
            notes.append(f"Kernels' compile time: {jit['compile_s']:.1f} s (the bundled sample with an empty cache "
                         f"{jit['cold_s']:.1f} s, warm {jit['warm_s']:.1f} s); a whole `rbpf run` process on "
                         f"{jit['start_scans']} scans with a warm cache {jit['start_s']:.2f} s.")
        record("speed", cmd, [{"title": "", "rows": rows}], notes)
    return 0


# ---- memory ------------------------------------------------------------------------------------------
MEMORY_LOGS = ("intel", "killian")
HELD = (("particle_maps_allocated_mb", "particle maps (allocated)"), ("particle_maps_in_use_mb", "in use"),
        ("scan_store_mb", "kept scans"), ("loop_closer_mb", "loop closer"), ("cells_mb", "final map cells"),
        ("rays_mb", "rays"))


def memory(a) -> int:
    data = ROOT / a.datasets
    tables = []
    with tempfile.TemporaryDirectory() as tmp:
        from rbpf.prepare import sample_log_path

        run_child(sample_log_path(), os.path.join(tmp, "warmup"), {"particles": 2})
        for name in a.only or MEMORY_LOGS:
            log = data / LOGS[name][0]
            if not log.exists():
                print(f"bench: {log} is absent; {name} skipped", file=sys.stderr)
                continue
            config = {"particles": 30, "linearUpdate": 0.5, "angularUpdate": 0.5, "seed": 0}
            r = run_child(log, os.path.join(tmp, name), config, str(data / LOGS[name][1]) if LOGS[name][1] else None)
            rows = [["stage", "resident", "peak so far", *(h for _, h in HELD)]]
            for stage, m in (r["memory"] or {}).items():
                rows.append([stage, f"{m['resident_mb']:.0f} MB", f"{m['peak_so_far_mb']:.0f} MB",
                             *(f"{m[k]:.1f} MB" if k in m else "" for k, _ in HELD)])
            rows.append(["process peak", "", f"**{r['peak_rss_mb']:.0f} MB**", *([""] * len(HELD))])
            err = f", `trajectory.txt` {_err(r['eval'])}" if r.get("eval") else ""
            tables.append({"title": f"{LOG_TITLES[name]}: {r['wall_s']:.0f} s wall, {r['cpu_s']:.0f} s CPU{err}",
                           "rows": rows})
            print(name, json.dumps(r["memory"]), f"peak {r['peak_rss_mb']:.0f} MB", flush=True)
    if a.record and tables:
        cmd = "python scripts/bench.py memory --record" + (" --only " + " ".join(a.only) if a.only else "")
        record("memory", cmd, tables)
    return 0


# ---- worlds ------------------------------------------------------------------------------------------
def worlds(a) -> int:
    sys.path.insert(0, str(ROOT / "scripts"))
    from forward_worlds import HEADER, WORLDS, run

    rows = [HEADER]
    with tempfile.TemporaryDirectory() as tmp:
        for name, sc in WORLDS.items():
            rows.append(run(name, sc, Path(tmp)))
            print(" | ".join(rows[-1]), flush=True)
    if a.record:
        record("worlds", "python scripts/bench.py worlds --record", [{"title": "", "rows": rows}])
    return 0


# ---- simulated logs through the filter -----------------------------------------------------------------
def simruns(a) -> int:
    sys.path.insert(0, str(ROOT / "scripts"))
    from sim_runs import table

    with tempfile.TemporaryDirectory() as tmp:
        rows = table(Path(tmp), a.seeds or [0, 1, 2])
    if a.record:
        cmd = "python scripts/bench.py simruns --record" + (" --seeds " + " ".join(map(str, a.seeds)) if a.seeds else "")
        record("simruns", cmd, [{"title": "", "rows": rows}])
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="job", required=True)
    jobs = {}
    for name, fn, help_ in (("accuracy", accuracy, "the error on the public logs' relations"),
                            ("speed", speed, "time, CPU and memory for a list of particle counts"),
                            ("memory", memory, "where a run's memory goes, stage by stage"),
                            ("worlds", worlds, "the known-pose maps of simulated worlds"),
                            ("simruns", simruns, "the filter on simulated logs, against their truth")):
        p = sub.add_parser(name, help=help_)
        p.add_argument("--record", action="store_true", help="keep the table in docs/bench and render the page")
        p.add_argument("--datasets", default="../shared/datasets", help="the public logs (relative: to the checkout)")
        jobs[name] = fn
    sub.add_parser("render", help="docs/benchmarks.md from docs/bench/*.json")
    acc = sub.choices["accuracy"]
    acc.add_argument("--only", nargs="+", choices=list(LOGS), help="these logs only")
    acc.add_argument("--seeds", type=int, nargs="+", help="these seeds instead of each log's own")
    sub.choices["simruns"].add_argument("--seeds", type=int, nargs="+", help="default: 0 1 2")
    sub.choices["memory"].add_argument("--only", nargs="+", choices=list(LOGS), help="these logs only")
    sp = sub.choices["speed"]
    sp.add_argument("log", nargs="?", help="default: Intel from --datasets, with its relations")
    sp.add_argument("--particles", type=int, nargs="+", default=[30, 300])
    sp.add_argument("--relations")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--no-compile", action="store_true", help="skip the compile-time measurement")
    sp.add_argument("--json", metavar="FILE", help="every figure of every run, written as each run ends")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a configuration key")
    sp.add_argument("--variant", action="append", default=[], metavar="KEY=VALUE[,...]",
                    help="run each particle count once per variant")
    a = ap.parse_args(argv)
    global STARTED_ON
    STARTED_ON = commit()            # the code measured, whatever is committed while the job runs
    if a.job == "render":
        print(render())
        return 0
    return jobs[a.job](a)


if __name__ == "__main__":
    sys.exit(main())
