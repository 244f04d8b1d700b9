"""``rbpf compare``: the raw-odometry map beside the filter's map (and kiss-icp's), with figures.

Every map is placed on one world-aligned canvas (same resolution, same origin), so the panels share their
limits in metres; the last panel overlays the occupied cells of all of them.
"""

from __future__ import annotations

import os

import numpy as np

from rbpf.errors import InputError
from rbpf.occupancy import OCCUPIED_THRESH as OCCUPIED

# panel colours (RGB): the trajectories, and the occupied cells in the overlay
COLOURS = {"odometry": (20, 150, 60), "filter": (220, 40, 40), "scan matching": (30, 120, 230)}


def find_relations(log: str):
    """A relations file beside the log: same name with ``.relations`` (``intel.clf`` -> ``intel.relations``)."""
    base = os.path.basename(log)
    for ext in (".gz", ".clf", ".log", ".bag", ".mcap", ".db3"):
        if base.endswith(ext):
            base = base[: -len(ext)]
    for ext in (".clf", ".log"):
        if base.endswith(ext):
            base = base[: -len(ext)]
    cand = os.path.join(os.path.dirname(log), base + ".relations")
    return cand if os.path.isfile(cand) else None


def canvas_of(maps, resolution: float):
    """(origin_xy, (height, width)) of the smallest cell-aligned canvas holding every (prob, origin) map."""
    lo = np.array([np.inf, np.inf])
    hi = -lo
    for prob, origin in maps:
        o = np.asarray(origin, dtype=np.float64)
        lo = np.minimum(lo, o)
        hi = np.maximum(hi, o + np.array([prob.shape[1], prob.shape[0]]) * resolution)
    lo = np.floor(lo / resolution + 1e-6) * resolution
    size = np.ceil((hi - lo) / resolution - 1e-6).astype(int)
    return lo, (int(size[1]), int(size[0]))


def place(prob, origin, canvas_origin, shape, resolution):
    """``prob`` copied into a NaN canvas of ``shape`` (row 0 = lowest y) at its world position."""
    out = np.full(shape, np.nan, dtype=np.float32)
    c0 = int(round((origin[0] - canvas_origin[0]) / resolution))
    r0 = int(round((origin[1] - canvas_origin[1]) / resolution))
    h, w = prob.shape
    out[r0:r0 + h, c0:c0 + w] = prob
    return out


def overlay(probs, names) -> np.ndarray:
    """White canvas; each map's occupied cells in its colour (where they coincide, the colours mix)."""
    h, w = probs[0].shape
    acc = np.zeros((h, w, 3), dtype=np.float64)
    cnt = np.zeros((h, w), dtype=np.float64)
    for prob, name in zip(probs, names):
        occ = np.nan_to_num(prob, nan=0.0) > OCCUPIED
        acc[occ] += COLOURS[name]
        cnt[occ] += 1
    img = np.full((h, w, 3), 255, dtype=np.uint8)
    hit = cnt > 0
    mix = acc[hit] / cnt[hit, None]
    # darken where several maps agree, so agreement reads as a solid wall
    mix *= (1.0 - 0.35 * (cnt[hit, None] - 1) / max(1, len(probs) - 1))
    img[hit] = np.clip(mix, 0, 255).astype(np.uint8)
    return img


def panel_title(name: str, fig: dict) -> str:
    """A panel's title: the estimate and its figures (relation error where relations are known)."""
    parts = [name]
    if "eval" in fig:
        e = fig["eval"]
        parts.append(f"{e['trans_mean']:.4f} m, {e['rot_mean']:.2f} deg mean error over {e['matched']} relations")
    parts.append(f"{100 * fig['endpoint_agreement']:.1f} % of end points on walls, path {fig['path_length_m']:.0f} m")
    return "\n".join(parts)


MARGIN_M = 1.0   # the panels' limits: the cells some map has evidence on, and this much round them


def figure(path, panels, resolution: float, titles) -> dict:
    """compare.png (:func:`rbpf.plots.compare_figure`): every map on the canvas of all of them, the panels'
    limits the union of the cells with evidence; returns the canvas (origin, size, limits, titles)."""
    from rbpf.occupancy import FREE_THRESH
    from rbpf.plots import compare_figure

    origin, shape = canvas_of([(p[1], p[2]) for p in panels], resolution)
    placed = [place(prob, o, origin, shape, resolution) for _, prob, o, _ in panels]
    with np.errstate(invalid="ignore"):
        ev = np.any([(p > OCCUPIED) | (p < FREE_THRESH) for p in placed], axis=0)
    rows, cols = np.nonzero(ev.any(axis=1))[0], np.nonzero(ev.any(axis=0))[0]
    if rows.size == 0:
        rows, cols = np.array([0, shape[0] - 1]), np.array([0, shape[1] - 1])
    limits = (origin[0] + cols[0] * resolution - MARGIN_M, origin[0] + (cols[-1] + 1) * resolution + MARGIN_M,
              origin[1] + rows[0] * resolution - MARGIN_M, origin[1] + (rows[-1] + 1) * resolution + MARGIN_M)
    extent = (origin[0], origin[0] + shape[1] * resolution, origin[1], origin[1] + shape[0] * resolution)
    ov = overlay(placed, [p[0] for p in panels])
    shown = compare_figure(path, [(name, prob, o, resolution, xy, t) for (name, prob, o, xy), t in zip(panels, titles)],
                           ov, extent, limits, {k: tuple(c / 255 for c in v) for k, v in COLOURS.items()})
    return {"origin": [float(origin[0]), float(origin[1])], "resolution": resolution, "width": shape[1],
            "height": shape[0], "limits": [float(v) for v in limits], "panels": [p[0] for p in panels] + ["overlay"],
            "titles": shown, "colours": {p[0]: list(COLOURS[p[0]]) for p in panels}}


def endpoint_agreement(log, stamps, poses, prob, origin, resolution, cfg, skip_bad_lines=False) -> float:
    """Share of the scans' beam end points (real returns) that land on an occupied cell (p > 0.65, within one
    cell) of the map, each scan placed at its pose in the trajectory. A consistent map scores high; a smeared
    one low, since other scans' rays clear its walls. (The share of confidently known cells does not tell the
    two apart: a smeared map also sweeps a large free area.)"""
    from rbpf.logs import open_log
    from rbpf.poses import compose

    occ = np.nan_to_num(prob, nan=0.0) > OCCUPIED
    # dilate by one cell
    pad = np.zeros((occ.shape[0] + 2, occ.shape[1] + 2), dtype=bool)
    for dr in (0, 1, 2):
        for dc in (0, 1, 2):
            pad[dr:dr + occ.shape[0], dc:dc + occ.shape[1]] |= occ
    pose_of = dict(zip(stamps, poses))
    hit = total = 0
    for scan in open_log(log, skip_bad_lines=skip_bad_lines, **cfg.source_options()):
        p = pose_of.get(scan.stamp_str)
        if p is None:
            continue
        r = scan.ranges.astype(np.float64)
        ok = np.isfinite(r) & (r > 0) & (r < cfg.maxRange) & (r <= cfg.maxUrange)
        if not ok.any():
            continue
        lx, ly, lt = compose(p, scan.laser_pose)
        a = lt + scan.angles[ok]
        x = lx + r[ok] * np.cos(a)
        y = ly + r[ok] * np.sin(a)
        c = np.floor((x - origin[0]) / resolution).astype(np.int64) + 1
        rr = np.floor((y - origin[1]) / resolution).astype(np.int64) + 1
        inside = (c >= 0) & (c < pad.shape[1]) & (rr >= 0) & (rr < pad.shape[0])
        hit += int(pad[rr[inside], c[inside]].sum())
        total += int(ok.sum())
    return hit / total if total else 0.0


def _trajectory_xy(path):
    from rbpf.outputs import read_trajectory

    stamps, poses = read_trajectory(path)
    return stamps, poses


def compare(log, out_dir, cfg, relations=None, skip_bad_lines=False, rrd=None, spawn=False, progress=None,
            scan_matching: bool = True):
    """Run the raw-odometry mapper, the filter and (``scan_matching``) kiss-icp alone on ``log`` into
    ``out_dir``/odometry, /filter, /scan_matching, and write ``compare.png`` and ``compare.json``."""
    from rbpf.accuracy import evaluate_files
    from rbpf.outputs import ensure_dir, read_map, write_json
    from rbpf.mapjob import MapJob
    from rbpf.pipeline import RunJob
    from rbpf.prepare import effective_config, resolve_log

    log = resolve_log(log)
    ensure_dir(out_dir)
    if relations is None:
        relations = find_relations(log)
    elif not os.path.isfile(relations):
        raise InputError(f"{relations}: no such relations file")
    # the first map is the log's own odometry whatever the filter's motion input ("none" has no poses of its own)
    odo = cfg.replace(odometry="wheel") if cfg.odometry == "none" else cfg
    runs = [("odometry", lambda d: MapJob(log, d, odo, skip_bad_lines=skip_bad_lines, progress=progress).run()),
            ("filter", lambda d: RunJob(log, d, cfg, skip_bad_lines=skip_bad_lines, progress=progress).run())]
    if scan_matching:
        sm = cfg.replace(odometry="kiss-icp" if cfg.odometry in ("wheel", "none") else cfg.odometry)
        runs.append(("scan matching",
                     lambda d: MapJob(log, d, sm, skip_bad_lines=skip_bad_lines, progress=progress).run()))
    panels, figures = [], {}
    res = None
    ecfg = effective_config(cfg, log, skip_bad_lines)
    for name, job in runs:
        d = os.path.join(out_dir, name.replace(" ", "_"))
        ensure_dir(d)
        m = job(d)
        prob, origin, res = read_map(os.path.join(d, "map.yaml"))
        stamps, poses = _trajectory_xy(os.path.join(d, "trajectory.txt"))
        # no map-only figures (the share of confident cells, the entropy): a smeared map sweeps a large free
        # area and scores well on them; the share of end points on walls tells consistent from smeared
        fig = {"folder": d, "map": {"width": int(prob.shape[1]), "height": int(prob.shape[0]),
                                    "origin": [float(origin[0]), float(origin[1])], "resolution": res},
               "trajectory_poses": len(stamps),
               "endpoint_agreement": endpoint_agreement(log, stamps, poses, prob, origin, res, ecfg,
                                                        skip_bad_lines),
               "path_length_m": float(np.sum(np.hypot(*np.diff(poses[:, :2], axis=0).T))) if len(poses) > 1
               else 0.0}
        if isinstance(m, dict) and "wall_s" in m:
            fig["wall_s"] = float(m["wall_s"])
        if relations:
            fig["eval"] = evaluate_files(os.path.join(d, "trajectory.txt"), relations)
        fig["title"] = panel_title(name, fig)
        figures[name] = fig
        panels.append((name, prob, origin, poses))
    canvas = figure(os.path.join(out_dir, "compare.png"), panels, res, [figures[p[0]]["title"] for p in panels])
    result = {"log": log, "relations": relations, "maps": figures, "canvas": canvas,
              "picture": os.path.join(out_dir, "compare.png")}
    write_json(os.path.join(out_dir, "compare.json"), result)
    if rrd or spawn:
        from rbpf.viz import log_compare

        log_compare(rrd, spawn, [(n.replace(" ", "_"), p, o, res, xy) for n, p, o, xy in panels])
    return result
