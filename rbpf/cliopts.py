"""The command line's shared options (the configuration's parameters, the log argument, --quiet, the Rerun
options) and what they build (the configuration, the viewer)."""

from __future__ import annotations

import argparse
import os

from rbpf.errors import UsageError


def _config_options(p: argparse.ArgumentParser, groups=None, leave_out=()) -> None:
    """Every parameter as an option of its name (but ``leave_out``, which the command spells its own way);
    those of ``groups`` (all when None) shown in --help, grouped, each with its meaning and default from the
    configuration's field metadata; the others still accepted."""
    import dataclasses

    from rbpf.config import GROUPS, Config

    p.add_argument("--config", metavar="TOML", help="configuration file (TOML, the parameters' names as keys); "
                   "options given here override it")
    shown = GROUPS if groups is None else groups
    p.usage = f"{p.prog} [LOG] [options]"
    boxes = {g: p.add_argument_group(f"{g} parameters") for g in GROUPS if g in shown}
    for f in dataclasses.fields(Config):
        if f.name in leave_out:
            continue
        group, meaning = f.metadata["group"], f.metadata["help"]
        kind = {"particles": int, "seed": int}.get(f.name)
        if group not in boxes:
            p.add_argument(f"--{f.name}", dest=f"cfg_{f.name}", metavar="V", default=None, help=argparse.SUPPRESS,
                           type=kind)
            continue
        d = f.default
        text = "not set" if d is None else ("true" if d is True else "false" if d is False else
                                            repr(d) if isinstance(d, str) else f"{d:g}" if isinstance(d, float)
                                            else str(d))
        boxes[group].add_argument(f"--{f.name}", dest=f"cfg_{f.name}", metavar="V", default=None, type=kind,
                                  help=f"{meaning} [{text}]".replace("%", "%%"))


def _config_from(args):
    from rbpf.config import Config

    cfg = Config.load(args.config) if getattr(args, "config", None) else Config()
    over = {k[4:]: v for k, v in vars(args).items() if k.startswith("cfg_") and v is not None}
    if over:
        d = {f: getattr(cfg, f) for f in Config.field_names()}
        d.update(over)
        cfg = Config.from_dict(d, "command line")
    return cfg


def _common_log(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", nargs="?", help="CARMEN log (.clf/.log, optionally .gz), ROS 1 .bag or ROS 2 bag folder; "
                   "the bundled sample if omitted")
    p.add_argument("--skip-bad-lines", action="store_true",
                   help="read on past malformed lines and report how many were skipped, by reason")
    _quiet_option(p)


def _quiet_option(p) -> None:
    p.add_argument("-q", "--quiet", action="store_true",
                   help="print nothing but warnings and errors (no progress bar, no notes, no final line)")


def _check_rrd(path):
    if path is None:
        return None
    parent = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(parent):
        raise UsageError(f"--rrd {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"--rrd {path}: folder {parent} is not writable")
    if os.path.isdir(path):
        raise UsageError(f"--rrd {path}: is a folder; give a file name such as run.rrd")
    return path


def _visualizer(args, top_k=None):
    """The Rerun viewer the options ask for (``top_k``: the particles' own maps shown, default the option's;
    0 where they all share one map)."""
    rrd = _check_rrd(args.rrd)
    if not (args.rerun or rrd):
        return None
    for name in ("viz_top_k", "viz_map_every", "viz_map_px"):
        if getattr(args, name, 0) < (0 if name == "viz_top_k" else 1):
            raise UsageError(f"--{name.replace('_', '-')} must be positive")
    from rbpf.viz import RerunViz

    return RerunViz(spawn=args.rerun, rrd=rrd, top_k=args.viz_top_k if top_k is None else top_k,
                    map_every=args.viz_map_every,
                    map_px=args.viz_map_px, recording_name=os.path.basename(args.log or "sample"))


def _viz_options(s, top_k: bool = True) -> None:
    """The Rerun options (``top_k``: with the particles' own maps, which localization has not)."""
    g = s.add_argument_group("watching the filter in Rerun")
    g.add_argument("--rerun", action="store_true", help="spawn the Rerun viewer and stream the run to it")
    g.add_argument("--rrd", metavar="FILE", help="save a Rerun recording to FILE (open it with: rerun FILE)")
    if top_k:
        g.add_argument("--viz-top-k", type=int, default=4, metavar="K", help="maps of the K best particles (4)")
    g.add_argument("--viz-map-every", type=int, default=25, metavar="N", help="log the maps every N updates (25)")
    g.add_argument("--viz-map-px", type=int, default=512, metavar="PX",
                   help="side of the square map pictures logged, in pixels; a pixel covers more cells (the "
                        "most occupied shown) as the map grows (512)")
