"""``rbpf compare``: the raw-odometry map beside the filter's map, on one canvas, with figures.

Every map is drawn into the same world-aligned canvas (same resolution, same origin), so the panels line up
pixel for pixel; the last panel overlays the occupied cells of all of them.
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


def grey(prob: np.ndarray) -> np.ndarray:
    """RGB of a map in the map_server grey scale of map.png (row 0 = lowest y)."""
    from rbpf.outputs import map_image

    return np.repeat(map_image(prob)[::-1][..., None], 3, axis=2)


def draw_path(img, xy, canvas_origin, resolution, colour, width: int = 1) -> None:
    """Draw the polyline ``xy`` (metres) into ``img`` (row 0 = lowest y), sampling each segment every half cell."""
    xy = np.asarray(xy, dtype=np.float64)[:, :2]
    if xy.shape[0] == 0:
        return
    if xy.shape[0] == 1:
        pts = xy
    else:
        seg = np.diff(xy, axis=0)
        n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / (0.5 * resolution)).astype(int))
        t = np.concatenate([np.arange(m) / m for m in n])
        i = np.repeat(np.arange(seg.shape[0]), n)
        pts = np.vstack([xy[i] + t[:, None] * seg[i], xy[-1:]])
    c = np.floor((pts[:, 0] - canvas_origin[0]) / resolution).astype(int)
    r = np.floor((pts[:, 1] - canvas_origin[1]) / resolution).astype(int)
    h, w = img.shape[:2]
    for dr in range(-(width // 2), width - width // 2):
        for dc in range(-(width // 2), width - width // 2):
            rr, cc = r + dr, c + dc
            ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
            img[rr[ok], cc[ok]] = colour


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


def render(panels, resolution: float, gap: int = 8):
    """The picture: one panel per map with its trajectory, then the overlay with every trajectory.
    ``panels``: list of (name, prob, origin, xy). Returns (RGB image with row 0 at the top, canvas info)."""
    origin, shape = canvas_of([(p[1], p[2]) for p in panels], resolution)
    placed = [place(prob, o, origin, shape, resolution) for _, prob, o, _ in panels]
    width = max(1, int(round(0.15 / resolution)))
    images = []
    for (name, _, _, xy), prob in zip(panels, placed):
        img = grey(prob)
        draw_path(img, xy, origin, resolution, COLOURS[name], width)
        images.append(img)
    ov = overlay(placed, [p[0] for p in panels])
    for name, _, _, xy in panels:
        draw_path(ov, xy, origin, resolution, COLOURS[name], width)
    images.append(ov)
    h = shape[0]
    sep = np.full((h, gap, 3), 255, dtype=np.uint8)
    row = []
    for i, img in enumerate(images):
        if i:
            row.append(sep)
        row.append(img[::-1])          # top of the picture = highest y
    info = {"origin": [float(origin[0]), float(origin[1])], "resolution": resolution, "panel_width": shape[1],
            "panel_height": shape[0], "gap": gap,
            "panels": [p[0] for p in panels] + ["overlay"],
            "colours": {p[0]: list(COLOURS[p[0]]) for p in panels}}
    return np.concatenate(row, axis=1), info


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
    from rbpf.maps import map_quality
    from rbpf.outputs import ensure_dir, read_map, write_json, write_png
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
        fig = {"folder": d, "map": {"width": int(prob.shape[1]), "height": int(prob.shape[0]),
                                    "origin": [float(origin[0]), float(origin[1])], "resolution": res},
               "map_quality": map_quality(prob), "trajectory_poses": len(stamps),
               "endpoint_agreement": endpoint_agreement(log, stamps, poses, prob, origin, res, ecfg,
                                                        skip_bad_lines),
               "path_length_m": float(np.sum(np.hypot(*np.diff(poses[:, :2], axis=0).T))) if len(poses) > 1
               else 0.0}
        if isinstance(m, dict) and "wall_s" in m:
            fig["wall_s"] = float(m["wall_s"])
        if relations:
            fig["eval"] = evaluate_files(os.path.join(d, "trajectory.txt"), relations)
        figures[name] = fig
        panels.append((name, prob, origin, poses))
    img, canvas = render(panels, res)
    write_png(os.path.join(out_dir, "compare.png"), img)
    result = {"log": log, "relations": relations, "maps": figures, "canvas": canvas,
              "picture": os.path.join(out_dir, "compare.png")}
    write_json(os.path.join(out_dir, "compare.json"), result)
    if rrd or spawn:
        from rbpf.viz import log_compare

        log_compare(rrd, spawn, [(n.replace(" ", "_"), p, o, res, xy) for n, p, o, xy in panels])
    return result
