"""The rbpf command line. Heavy modules are imported inside the commands, so ``rbpf --help`` is instant.
Known errors become one line on stderr and exit code 2; no traceback."""

from __future__ import annotations

import argparse
import json
import os
import sys

from rbpf.cliopts import (_check_rrd, _common_log, _config_from, _config_options, _quiet_option, _visualizer,
                          _viz_options)
from rbpf.errors import RbpfError, UsageError


QUIET = {"on": False}   # --quiet: no progress, no notes, no final line; warnings and errors still print


def _note(msg: str) -> None:
    """What a run chose or did (stderr), unless --quiet."""
    if not QUIET["on"]:
        print(msg, file=sys.stderr)


def _done(msg: str) -> None:
    """A command's final line (stdout), unless --quiet."""
    if not QUIET["on"]:
        print(msg)


def _shown():
    """The progress bar's and the compile notice's setting: off with --quiet, else on a terminal only."""
    return False if QUIET["on"] else None


def _report_ranges(m) -> None:
    r = m.get("ranges") or {}
    if r.get("why") and r["why"] != "set by the configuration":
        _note(f"ranges: {r['why']}")
    lag = m.get("odometry_lag") or {}
    if lag.get("seconds"):
        _note(lag['why'])


def cmd_map(args) -> int:
    from rbpf.mapjob import MapJob
    from rbpf.progress import compile_notice

    compile_notice(_shown())

    cfg = _config_from(args)
    m = MapJob(args.log, args.out, cfg, poses=args.poses, skip_bad_lines=args.skip_bad_lines,
               progress=_shown(), model=args.model).run()
    _report_skipped(m)
    _report_ranges(m)
    _done(f"map: {m['scans_integrated']} scans -> {args.out}/map.pgm ({m['map']['width']}x{m['map']['height']} "
          f"cells of {cfg.delta} m), {m['wall_s']:.1f} s")
    return 0


def cmd_run(args) -> int:
    from rbpf import api
    from rbpf.progress import compile_notice

    compile_notice(_shown())

    from rbpf.stopping import interruptible

    if args.resume:
        if args.out and os.path.abspath(args.out) != os.path.abspath(args.resume):
            raise UsageError("--resume DIR continues in DIR; do not give another --out")
        args.out = args.resume
    elif not args.out:
        raise UsageError("--out DIR is required (or --resume DIR)")
    cfg = _config_from(args)
    start = None
    if args.initialPose is not None:
        from rbpf.localize import parse_pose

        start = parse_pose(args.initialPose, "--initialPose")
    viz = _visualizer(args)
    with interruptible() as stop:
        m = api.run(args.log, args.out, config=cfg, progress=_shown(), skip_bad_lines=args.skip_bad_lines, stop=stop,
                    visualizer=viz, checkpoint_every=args.checkpoint_every, resume=bool(args.resume),
                    release_compiler_pages=not args.keep_llvm_pages, continue_from=args.continue_from,
                    initial_pose=start).metrics
    _report_skipped(m)
    _report_ranges(m)
    for j in m.get("odometry_jumps", []):
        print(f"warning: odometry jumped {j['metres']:.1f} m at {m['log']}:{j['line']} (scan {j['stamp']}); "
              f"the jump was cut out and the filter re-localised", file=sys.stderr)
    if m.get("depletion_warning"):
        print(f"warning: {m['depletion_warning']}", file=sys.stderr)
    if m.get("odometry_warning"):
        print(f"warning: {m['odometry_warning']}", file=sys.stderr)
    c = m.get("continued")
    if c:
        x, y, th = c["pose"]
        _note(f"continued from {c['folder']} ({c['scans']} earlier scans): this log starts at "
              f"{x:.3f},{y:.3f},{th:.4f}, {c['how']}")
    if m.get("interrupted"):
        print(f"run: interrupted by {m['interrupted']} after {m['scans']} scans; trajectory, map and metrics "
              f"so far written to {args.out}", file=sys.stderr)
        return 143 if m["interrupted"] == "SIGTERM" else 130
    _done(f"run: {m['scans']} scans, {m['updates']} updates, {m['resamplings']} resamplings, "
          f"{m['wall_s']:.1f} s -> {args.out}")
    return 0


def cmd_compare(args) -> int:
    from rbpf.compare import compare

    cfg = _config_from(args)
    rrd = _check_rrd(args.rrd)
    r = compare(args.log, args.out, cfg, relations=args.relations, skip_bad_lines=args.skip_bad_lines,
                rrd=rrd, spawn=args.rerun, scan_matching=not args.no_scan_matching, progress=_shown())
    for name, f in r["maps"].items():
        line = f"compare: {name:13s} "
        if "eval" in f:
            e = f["eval"]
            line += f"{e['trans_mean']:.4f} m {e['rot_mean']:.3f} deg over {e['matched']} relations; "
        line += (f"map {f['map']['width']}x{f['map']['height']}, end points on walls {f['endpoint_agreement']:.3f}, "
                 f"path {f['path_length_m']:.0f} m")
        _done(line)
    _done(f"compare: -> {r['picture']}, {os.path.join(args.out, 'compare.json')}")
    return 0


def cmd_localize(args) -> int:
    from rbpf.localize import SPREAD, UPDATE, LocalizeJob, parse_pose
    from rbpf.progress import compile_notice

    compile_notice(_shown())
    cfg = _config_from(args)
    if not args.config and args.cfg_linearUpdate is None and args.cfg_angularUpdate is None:
        cfg = cfg.replace(linearUpdate=UPDATE[0], angularUpdate=UPDATE[1])
    start = parse_pose(args.initialPose, "--initialPose") if args.initialPose else None
    spread = parse_pose(args.initialSpread, "--initialSpread") if args.initialSpread else SPREAD
    m = LocalizeJob(args.log, args.map, args.out, cfg, initial_pose=start, spread=spread,
                    global_search=args.global_search, min_particles=args.minParticles,
                    max_particles=args.maxParticles, skip_bad_lines=args.skip_bad_lines, progress=_shown(),
                    visualizer=_visualizer(args, top_k=0)).run()
    _report_skipped(m)
    for n in m["notes"]:
        _note(n)
    if m["warning"]:
        print(f"warning: {m['warning']}", file=sys.stderr)
    c = m["converged"]
    when = f"converged at update {c['update']}" if c["update"] is not None else "did not converge"
    _done(f"localize: {m['scans']} scans, {m['updates']} updates, {when}, {100 * m['endpoint_agreement']:.0f} % "
          f"of end points on the map's walls, {m['wall_s']:.1f} s -> {args.out}")
    return 0 if m["warning"] is None else 3


def cmd_convert(args) -> int:
    from rbpf.convert import convert

    cfg = _config_from(args)
    info = convert(args.log, args.out, args.to, cfg, skip_bad_lines=args.skip_bad_lines, storage=args.storage)
    _report_skipped(info)
    for n in info.get("notes", []):
        print(f"warning: {n}", file=sys.stderr)
    if info.get("mount_spread", 0) > 1e-3:
        print(f"warning: the laser mount varies by up to {info['mount_spread']:.4f} within the log; "
              f"/tf_static holds the median {info['mount']}", file=sys.stderr)
    _done(f"convert: {info['scans']} scans -> {args.out}")
    return 0


def cmd_odometry(args) -> int:
    from rbpf.mapjob import MapJob

    cfg = _config_from(args)
    if cfg.odometry == "wheel":
        cfg = cfg.replace(odometry="kiss-icp")
    m = MapJob(args.log, args.out, cfg, skip_bad_lines=args.skip_bad_lines, progress=_shown()).run()
    _report_skipped(m)
    _done(f"odometry ({cfg.odometry}): {m['scans_integrated']} scans -> {args.out}/trajectory.txt, "
          f"{args.out}/map.pgm, {m['wall_s']:.1f} s")
    return 0


def cmd_eval(args) -> int:
    from rbpf.accuracy import evaluate, read_relations, read_trajectory, relation_errors

    stamps, poses = read_trajectory(args.trajectory)
    relations = read_relations(args.relations)
    r = evaluate(stamps, poses, relations)
    if args.plot:
        from rbpf.plots import relation_plot

        relation_plot(args.plot, *relation_errors(stamps, poses, relations), r,
                      title=f"{os.path.basename(args.trajectory)} against {os.path.basename(args.relations)}")
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        print(f"relations   {r['matched']} of {r['total']} matched (coverage {r['coverage']:.3f})")
        print(f"translation {r['trans_mean']:.4f} +- {r['trans_std']:.4f} m   "
              f"(squared {r['trans2_mean']:.5f} +- {r['trans2_std']:.5f} m^2)")
        print(f"rotation    {r['rot_mean']:.4f} +- {r['rot_std']:.4f} deg "
              f"(squared {r['rot2_mean']:.4f} +- {r['rot2_std']:.4f} deg^2)")
    return 0


def cmd_simulate(args) -> int:
    from rbpf.sim import SimConfig, simulate

    sc = SimConfig(seed=args.seed, loops=args.loops, beams=args.beams, fov_deg=args.fov,
                   odom_noise=not args.exact_odometry, world=args.world)
    info = simulate(args.out, sc, gzip_log=args.gzip)
    _done(f"simulate: {info['scans']} scans -> {info['log']}")
    return 0


def _report_skipped(m) -> None:
    skipped = m.get("read", {}).get("lines_skipped", {})
    if skipped:
        total = sum(skipped.values())
        parts = ", ".join(f"{n} {r}" for r, n in sorted(skipped.items()))
        print(f"warning: {total} lines skipped: {parts}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rbpf", description="2D laser SLAM: a Rao-Blackwellized particle filter "
                                "over copy-on-write occupancy grids (GMapping family).")
    from rbpf import __version__

    p.add_argument("--version", action="version", version=f"rbpf {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("run", help="SLAM: the particle filter on a log -> corrected trajectory and map")
    _common_log(s)
    s.add_argument("--out", metavar="DIR", help="output folder")
    s.add_argument("--checkpoint-every", type=int, default=0, metavar="N",
                   help="save the filter state every N updates (Ctrl-C / SIGTERM always save one)")
    s.add_argument("--resume", metavar="DIR", help="continue the run whose checkpoint is in DIR (same log, config, seed)")
    s.add_argument("--continue", dest="continue_from", metavar="DIR",
                   help="extend the map of the earlier run whose outputs are in DIR with this log; the outputs "
                        "cover both logs' scans")
    s.add_argument("--initialPose", metavar="x,y,theta",
                   help="with --continue: this log's first pose on the earlier map (default: found by global "
                        "localization on it)")
    s.add_argument("--keep-llvm-pages", action="store_true",
                   help="keep LLVM's code pages resident after the kernels are loaded (by default they are handed "
                        "back to the system: 60-70 MB less peak memory)")
    _viz_options(s)
    _config_options(s)
    s.set_defaults(func=cmd_run)

    s = sub.add_parser("compare", help="raw-odometry map vs corrected map: compare.png and compare.json")
    _common_log(s)
    s.add_argument("--out", required=True, metavar="DIR", help="output folder")
    s.add_argument("--relations", metavar="FILE",
                   help="benchmark relations for the error of each trajectory (default: LOG's .relations beside it)")
    s.add_argument("--rerun", action="store_true", help="show the maps side by side in the Rerun viewer")
    s.add_argument("--rrd", metavar="FILE", help="save the side-by-side maps as a Rerun recording")
    s.add_argument("--no-scan-matching", action="store_true",
                   help="leave out the third map, kiss-icp scan matching alone (rbpf odometry)")
    _config_options(s)
    s.set_defaults(func=cmd_compare)

    _localize_parser(sub)

    s = sub.add_parser("map", help="mapping with known poses (raw odometry or a trajectory file)")
    _common_log(s)
    s.add_argument("--out", required=True, metavar="DIR", help="output folder")
    s.add_argument("--poses", default="odometry", metavar="odometry|FILE",
                   help="'odometry' (default) or a 't x y theta' trajectory file (e.g. a run's trajectory.txt)")
    s.add_argument("--model", choices=["inverse", "forward"], default="inverse",
                   help="'inverse' (log-odds of the inverse sensor model, the default here) or 'forward' (the map "
                        "that best explains every beam under a beam model; slower)")
    _config_options(s, ("map", "input"), leave_out=("mapModel",))
    s.set_defaults(func=cmd_map)

    s = sub.add_parser("odometry", help="scan-matching-only trajectory (kiss-icp) and its map")
    _common_log(s)
    s.add_argument("--out", required=True, metavar="DIR", help="output folder")
    _config_options(s, ("odometry", "map", "input"))
    s.set_defaults(func=cmd_odometry)

    s = sub.add_parser("convert", help="CARMEN log -> ROS bag, or ROS bag -> CARMEN log")
    _common_log(s)
    s.add_argument("--to", required=True, choices=["bag2", "bag1", "carmen"],
                   help="bag2: ROS 2 bag folder; bag1: ROS 1 .bag file; carmen: CARMEN text log")
    s.add_argument("--out", required=True, metavar="PATH", help="the bag (folder or .bag) or log to write")
    s.add_argument("--storage", default="sqlite3", choices=["sqlite3", "mcap"], help="ROS 2 storage (sqlite3)")
    _config_options(s, ("input",))
    s.set_defaults(func=cmd_convert)

    s = sub.add_parser("eval", help="relative-pose error against a benchmark relations file (Kuemmerle 2009)")
    s.add_argument("trajectory", help="'t x y theta' trajectory (a run's trajectory.txt)")
    s.add_argument("relations", help="relations file 't1 t2 x y z roll pitch yaw'")
    s.add_argument("--json", action="store_true", help="print the figures as JSON")
    s.add_argument("--plot", metavar="FILE.png", help="also draw every relation's error against time, the worst "
                   "marked, and a histogram")
    s.set_defaults(func=cmd_eval)

    _simulate_parser(sub)
    return p


def _localize_parser(sub) -> None:
    from rbpf.localize import MAX_PARTICLES, MIN_PARTICLES

    s = sub.add_parser("localize", help="Monte Carlo localization of a log on a fixed map (map_server YAML + PGM)")
    _common_log(s)
    s.add_argument("--map", required=True, metavar="MAP.yaml", help="the map: map_server YAML and its PGM image")
    s.add_argument("--out", required=True, metavar="DIR", help="output folder")
    s.add_argument("--initialPose", metavar="x,y,theta",
                   help="the first scan's pose in the map's frame (default: its odometry pose, as in an rbpf "
                        "run of the same log)")
    s.add_argument("--global", dest="global_search", action="store_true",
                   help="no initial pose: search the whole map for the first scan's best places and let the "
                        "particles converge as the robot moves")
    s.add_argument("--minParticles", type=int, default=MIN_PARTICLES, metavar="N",
                   help=f"the fewest particles KLD sampling keeps [{MIN_PARTICLES}]")
    s.add_argument("--maxParticles", type=int, default=MAX_PARTICLES, metavar="N",
                   help=f"the most particles (--global starts with these) [{MAX_PARTICLES}]")
    s.add_argument("--initialSpread", metavar="sx,sy,stheta",
                   help="standard deviations of the initial particles round it (m, m, rad) [0.1,0.1,0.05]")
    _viz_options(s, top_k=False)
    _config_options(s, ("filter", "motion", "scan matching", "proposal and resampling", "odometry", "input"))
    s.set_defaults(func=cmd_localize)


def _simulate_parser(sub) -> None:
    s = sub.add_parser("simulate", help="make a log with ground truth: walls, a looping path, laser, drifting odometry")
    s.add_argument("--out", required=True, metavar="DIR")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--loops", type=int, default=2, help="times round the loop")
    s.add_argument("--beams", type=int, default=181)
    s.add_argument("--fov", type=float, default=180.0, help="field of view (degrees)")
    s.add_argument("--world", default="ring", choices=["ring", "corridor", "hall", "partitions"],
                   help="ring: a ring corridor with pillars (24 x 16 m); corridor: a 60 x 12 m loop of plain 2 m "
                   "corridors; hall: a 40 x 30 m hall with six pillars")
    s.add_argument("--exact-odometry", action="store_true", help="odometry equal to the ground truth")
    s.add_argument("--gzip", action="store_true", help="write the log gzipped")
    _quiet_option(s)
    s.set_defaults(func=cmd_simulate)


def _unknown_options(parser, args, extras) -> str:
    """argparse's complaint about unknown arguments, with the nearest option of the command for each."""
    import difflib

    sub = parser
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction) and getattr(args, "command", None) in a.choices:
            sub = a.choices[args.command]
    known = [o for o in sub._option_string_actions if o.startswith("--")]
    parts = []
    for x in extras:
        if x.startswith("-"):
            near = difflib.get_close_matches(x.split("=")[0], known, n=1, cutoff=0.6)
            parts.append(f"{x} (did you mean {near[0]}?)" if near else x)
        else:
            parts.append(x)
    return f"{sub.prog}: error: unrecognized arguments: {' '.join(parts)}"


def main(argv=None) -> int:
    parser = build_parser()
    args, extras = parser.parse_known_args(argv)
    if extras:
        print(_unknown_options(parser, args, extras), file=sys.stderr)
        return 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    QUIET["on"] = bool(getattr(args, "quiet", False))
    try:
        return int(args.func(args) or 0)
    except RbpfError as e:
        print(f"rbpf {args.command}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"rbpf {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
