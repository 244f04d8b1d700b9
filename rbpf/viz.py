"""Watching the filter in Rerun. The only module that imports ``rerun``.

The run loop always talks to a visualiser; :class:`NullViz` does nothing, so the filter never asks whether a
viewer is on. :class:`RerunViz` logs, on the ``scan`` (sequence: scan index in the log) and ``time`` (the log's
timestamps) timelines (Rerun's own ``log_time`` is turned off, so a recording is reproducible):

``world/map``               the best particle's map, an image placed in metres (the entity's Transform3D:
                            translation = its corner, scale = metres per pixel), every ``map_every`` updates;
                            always ``map_px`` pixels square (a map that outgrows it is drawn with twice the
                            cells a pixel), so that the viewer sees one image size per entity
``world/final_map``         the final map at the last scan (``world/map`` is cleared then)
``world/particles``         every particle's pose, radius and colour by weight
``world/best/path``         the best particle's path, every update; ``world/best/pose`` its pose, drawn
                            above the particles in red
``world/odometry/path``     the raw odometry of the updates, every update
``world/scan``              the scan's end points at the best pose (radius in screen points)
``world/ancestry/splits``   where each particle's path leaves the best particle's path
``particles/<r>/map|path|pose``  the maps, paths and poses of the top-k particles by weight (r = rank
                            0..k-1); ``particles/<r>/title`` a label with the particle's number and weight
                            at the top of its picture
``stats/neff``, ``stats/resampled`` (a point at each resampling), ``stats/scan_match_score``,
``stats/weights`` (bar chart), ``stats/ancestors`` (distinct ancestors ``depth`` updates back),
``stats/common_ancestor_age`` (updates back to the most recent common ancestor of all particles; the start
pose, which all were given, where their paths share no update)

A log whose clock is not Unix time (its stamps before 1980) gets ``time`` as seconds from its first update.

Rerun's 2D views draw y downwards; ``world`` and each ``particles/<r>`` carry a static y flip so that maps
appear as in map.png (x right, y up) while every entity below them is in metres, in the map frame.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TIMELINE_SCAN = "scan"
TIMELINE_TIME = "time"
UNIX_FROM = 315532800.0       # 1980-01-01: a log's clock that starts earlier is not a wall clock
SERIES = {"stats/neff": ("Neff", [40, 120, 230]), "stats/scan_match_score": ("scan match score", [230, 120, 40]),
          "stats/ancestors": ("distinct ancestors", [40, 170, 90]),
          "stats/common_ancestor_age": ("updates back to the common ancestor", [200, 60, 160])}


class NullViz:
    """The visualiser when none is asked for."""

    def update(self, pf, scan, k, info) -> None:
        pass

    def finish(self, pf, scan_index, stamp, prob=None, origin=None, resolution=None) -> None:
        pass

    def close(self) -> None:
        pass


def downsample_max(prob: np.ndarray, factor: int) -> np.ndarray:
    """Occupancy max over ``factor`` x ``factor`` blocks (walls survive), NaN only where a block is unobserved."""
    if factor <= 1:
        return prob
    h, w = prob.shape
    out = np.full((-(-h // factor), -(-w // factor)), np.nan, dtype=np.float32)
    _block_max(prob, int(factor), out)
    return out


@njit(cache=True)
def _block_max(prob, f, out):
    """out[i // f, j // f] = the largest non-NaN prob[i, j] of each block (one pass, no copy of the map)."""
    h, w = prob.shape
    for i in range(h):
        for j in range(w):
            v = prob[i, j]
            if not np.isnan(v):
                o = out[i // f, j // f]
                if np.isnan(o) or v > o:
                    out[i // f, j // f] = v


def map_png(prob: np.ndarray, max_px: int):
    """(png bytes, factor, (height, width)) of a map, row 0 of the PNG = lowest y, downsampled so that its
    longer side is at most ``max_px`` pixels."""
    from rbpf.outputs import _png_bytes, map_image

    factor = max(1, int(math.ceil(max(prob.shape) / float(max_px)))) if max_px > 0 else 1
    small = downsample_max(prob, factor)
    img = map_image(small)[::-1]           # map_image puts the top row first; here row 0 is the lowest y
    img = np.ascontiguousarray(img)
    return _png_bytes(img), factor, img.shape


def weight_colours(w: np.ndarray) -> np.ndarray:
    """RGB per particle: dark blue (lowest weight) to yellow (highest), relative to the current weights."""
    w = np.asarray(w, dtype=np.float64)
    span = w.max() - w.min()
    t = (w - w.min()) / span if span > 0 else np.ones_like(w)
    lo = np.array([40, 40, 160.0])
    hi = np.array([250, 220, 30.0])
    return (lo + t[:, None] * (hi - lo)).astype(np.uint8)


def split_nodes(tree, leaves: np.ndarray, ref: int) -> np.ndarray:
    """For each leaf, the node where its path joins the path to ``ref`` (all leaves are at the same depth)."""
    a = np.asarray(leaves, dtype=np.int64).copy()
    b = np.full(a.shape, int(ref), dtype=np.int64)
    live = a != b
    while live.any():
        pa = tree.parent[a[live]]
        pb = tree.parent[b[live]]
        idx = np.nonzero(live)[0]
        stop = (pa < 0) | (pb < 0)
        a[idx[~stop]] = pa[~stop]
        b[idx[~stop]] = pb[~stop]
        live[idx[stop]] = False
        live &= a != b
    return a


def common_ancestor_age(tree, leaves: np.ndarray) -> int:
    """Generations back to the most recent common ancestor of all leaves (all at one depth). Where they
    share no node, their common ancestor is the start pose they were all given: one generation before the
    roots."""
    k = np.unique(np.asarray(leaves, dtype=np.int64))
    age = 0
    while k.size > 1:
        p = tree.parent[k]
        age += 1
        if (p < 0).any():
            return age
        k = np.unique(p)
    return age


def _set_sinks(rr, rec, spawn, rrd) -> None:
    """A live viewer (spawned) and/or a recording file. The viewer installed beside this Python is found even
    when its folder is not on PATH (a venv used without activating it)."""
    import os
    import shutil
    import sys

    from rbpf.errors import OutputError

    sinks = []
    if spawn:
        here = os.path.join(os.path.dirname(sys.executable), "rerun")
        path = here if shutil.which("rerun") is None and os.path.isfile(here) else None
        try:
            rr.spawn(connect=False, executable_path=path, recording=rec)
        except Exception as e:
            raise OutputError(f"--rerun: cannot start the Rerun viewer ({e}); save a recording with --rrd FILE "
                              f"and open it with 'rerun FILE'") from None
        sinks.append(rr.GrpcSink())
    if rrd:
        try:
            sinks.append(rr.FileSink(str(rrd)))
        except Exception as e:
            raise OutputError(f"--rrd {rrd}: cannot write the recording ({e})") from None
    if sinks:
        rec.set_sinks(*sinks)


def _close(rec, spawn) -> None:
    """Flush and close. A viewer that went away (closed, or no display to open on) must not hold the end of
    the run hostage nor lose its outputs: after 10 s the rest of the live stream is dropped, with a warning."""
    import sys

    try:
        rec.flush(timeout_sec=10.0 if spawn else 1e38)
    except RuntimeError as e:
        print(f"warning: the Rerun viewer did not take the whole stream ({e}); a recording saved with --rrd "
              f"is complete", file=sys.stderr)
    rec.disconnect()


class RerunViz:
    """Logs the filter to Rerun: a live viewer (``spawn``), a recording file (``rrd``), or both."""

    def __init__(self, spawn: bool = False, rrd: str | None = None, top_k: int = 4, map_every: int = 25,
                 map_px: int = 512, app_id: str = "rbpf", recording_name: str | None = None):
        import rerun as rr

        self.rr = rr
        self.spawn = bool(spawn)
        self.top_k = max(0, int(top_k))
        self.map_every = max(1, int(map_every))
        self.map_px = int(map_px)
        self.rec = rr.RecordingStream(app_id)
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        _set_sinks(rr, self.rec, spawn, rrd)
        if recording_name:
            self.rec.send_recording_name(recording_name)
        self.odom = []
        self._blueprint_sent = False
        self._updates = 0
        self._canvases = {}
        self._t0 = None

    # -- helpers -----------------------------------------------------------------------------------------
    def _time(self, k, stamp):
        self.rec.set_time(TIMELINE_SCAN, sequence=int(k))
        if self._t0 is None:
            self._t0 = float(stamp)
        if self._t0 >= UNIX_FROM:
            self.rec.set_time(TIMELINE_TIME, timestamp=float(stamp))
        else:
            self.rec.set_time(TIMELINE_TIME, duration=float(stamp) - self._t0)

    def _static(self, n_top):
        rr = self.rr
        flip = rr.Transform3D(scale=[1.0, -1.0, 1.0])
        self.rec.log("world", flip, static=True)
        for r in range(n_top):
            self.rec.log(f"particles/{r}", flip, static=True)
        self.rec.log("stats/resampled", rr.SeriesPoints(markers="circle", marker_sizes=4.0, colors=[230, 40, 40],
                                                        names="resampled"), static=True)
        for path, (name, colour) in SERIES.items():
            self.rec.log(path, rr.SeriesLines(colors=[colour], names=[name]), static=True)
        self.rec.send_blueprint(self.blueprint(n_top))
        self._blueprint_sent = True

    def blueprint(self, n_top: int):
        import rerun.blueprint as rrb

        world = rrb.Spatial2DView(origin="/", contents="/world/**", name="world")
        plots = rrb.Vertical(
            rrb.TimeSeriesView(origin="/stats", contents=["/stats/neff", "/stats/resampled"], name="Neff"),
            rrb.TimeSeriesView(origin="/stats", contents=["/stats/scan_match_score"], name="scan match score"),
            rrb.TimeSeriesView(origin="/stats", contents=["/stats/ancestors", "/stats/common_ancestor_age"],
                               name="ancestry"),
            rrb.BarChartView(origin="/stats/weights", name="weights"),
        )
        tops = [rrb.Spatial2DView(origin="/", contents=f"/particles/{r}/**", name=f"particle rank {r}")
                for r in range(n_top)]
        cols = [world]
        if tops:
            cols.append(rrb.Grid(*tops, grid_columns=2))
        cols.append(plots)
        return rrb.Blueprint(rrb.Horizontal(*cols, column_shares=[3, 3, 2][:len(cols)]), collapse_panels=False)

    def _log_map(self, path, prob, origin, resolution):
        rr = self.rr
        png, factor, _ = map_png(prob, self.map_px)
        s = resolution * factor
        self.rec.log(path, rr.EncodedImage(contents=png, media_type="image/png", draw_order=-10.0),
                     rr.Transform3D(translation=[float(origin[0]), float(origin[1]), 0.0], scale=[s, s, 1.0]))

    def _canvas(self, path, ext):
        """(i0, j0, size, f) of the picture logged at ``path``: size x size pixels of f x f cells from cell
        (i0, j0). It stays while the map's cells ``ext`` fit; a map that outgrows it gets f doubled (until it
        fits) and the canvas centred on it, the picture the same size."""
        size = self.map_px
        i0, j0, i1, j1 = (int(v) for v in ext)
        c = self._canvases.get(path)
        if c is not None and c[0] <= i0 and c[1] <= j0 and i1 <= c[0] + size * c[3] and j1 <= c[1] + size * c[3]:
            return c
        f = c[3] if c is not None else 1
        while max(i1 - i0, j1 - j0) > size * f:
            f *= 2
        c = ((i0 + i1) // 2 - size * f // 2, (j0 + j1) // 2 - size * f // 2, size, f)
        self._canvases[path] = c
        return c

    def _title(self, path, text, resolution):
        """A label at the top middle of the picture at ``path``/map (so that no view edge cuts it)."""
        c = self._canvases.get(f"{path}/map")
        if c is None:
            return
        i0, j0, size, f = c
        side = size * f * resolution
        at = [[(i0 + 0.5 * size * f) * resolution, j0 * resolution + 0.94 * side]]
        self.rec.log(f"{path}/title", self.rr.Points2D(at, radii=self.rr.Radius.ui_points(0.5), colors=[60, 60, 60],
                                                       labels=[text], show_labels=True, draw_order=50.0))

    def _log_thumb(self, path, grids, k, model):
        from rbpf.maps import thumbnail
        from rbpf.outputs import _png_bytes

        ext = grids.extent_cells(k)
        if ext is None:
            return
        img, origin, s = thumbnail(grids, k, self.map_px, model, canvas=self._canvas(path, ext))
        self.rec.log(path, self.rr.EncodedImage(contents=_png_bytes(img, level=1), media_type="image/png",
                                                draw_order=-10.0),
                     self.rr.Transform3D(translation=[float(origin[0]), float(origin[1]), 0.0], scale=[s, s, 1.0]))

    def _path(self, tree, leaf):
        _, poses = tree.path(int(leaf))
        return poses[:, :2]

    # -- the run loop ------------------------------------------------------------------------------------
    def update(self, pf, scan, k, info) -> None:
        rr = self.rr
        from rbpf.mapper import beam_ends

        n_top = min(self.top_k, pf.n)
        if not self._blueprint_sent:
            self._static(n_top)
        self._time(k, scan.stamp)
        self._updates += 1
        w = np.asarray(info["weights"], dtype=np.float64)
        best = pf.best()
        poses = pf.poses
        radii = 0.03 + 0.25 * np.sqrt(w / max(w.max(), 1e-300))
        self.rec.log("world/particles", rr.Points2D(poses[:, :2], radii=radii, colors=weight_colours(w),
                                                    draw_order=20.0))
        self.rec.log("world/best/pose", rr.Points2D(poses[best:best + 1, :2], radii=0.12, colors=[255, 40, 40],
                                                    draw_order=40.0),
                     rr.Arrows2D(origins=poses[best:best + 1, :2],
                                 vectors=[[0.6 * math.cos(poses[best, 2]), 0.6 * math.sin(poses[best, 2])]],
                                 colors=[255, 40, 40], draw_order=40.0))
        self.odom.append(np.array(scan.odom[:2], dtype=np.float64))
        _, ex, ey, hit = beam_ends(poses[best:best + 1], np.asarray(scan.laser_pose, dtype=np.float64),
                                   scan.ranges, scan.angles, pf.model.max_range, pf.model.max_urange)[1:]
        pts = np.stack([ex[0][hit], ey[0][hit]], axis=1)
        pts = pts[np.isfinite(pts).all(axis=1)]
        self.rec.log("world/scan", rr.Points2D(pts, radii=rr.Radius.ui_points(2.0), colors=[230, 60, 200],
                                               draw_order=30.0))
        self.rec.log("stats/neff", rr.Scalars(float(info["neff"])))
        if info.get("resampled"):
            self.rec.log("stats/resampled", rr.Scalars(float(info["neff"])))
        score = np.asarray(info["score"], dtype=np.float64)
        self.rec.log("stats/scan_match_score", rr.Scalars(float(score[best]) if score.size else 0.0))
        self.rec.log("stats/weights", rr.BarChart(w))
        if "ancestors" in info:
            self.rec.log("stats/ancestors", rr.Scalars(float(info["ancestors"])))
        self.rec.log("world/best/path", rr.LineStrips2D([self._path(pf.tree, pf.nodes[best])],
                                                        colors=[255, 40, 40], radii=0.03, draw_order=35.0))
        self.rec.log("world/odometry/path", rr.LineStrips2D([np.array(self.odom)], colors=[120, 120, 120],
                                                            radii=0.03, draw_order=10.0))
        if self._updates % self.map_every == 1 or self.map_every == 1:
            self.rec.log("stats/common_ancestor_age", rr.Scalars(float(common_ancestor_age(pf.tree, pf.nodes))))
            sp = split_nodes(pf.tree, pf.nodes, pf.nodes[best])
            self.rec.log("world/ancestry/splits", rr.Points2D(pf.tree.pose[sp, :2], radii=0.1,
                                                              colors=[60, 200, 255]))
            self._log_thumb("world/map", pf.grids, best, "logodds")
            order = np.argsort(-w, kind="stable")[:n_top]
            for r, i in enumerate(order):
                self._log_thumb(f"particles/{r}/map", pf.grids, int(i), "logodds")
                self.rec.log(f"particles/{r}/path", rr.LineStrips2D([self._path(pf.tree, pf.nodes[i])],
                                                                    colors=[255, 160, 40], radii=0.03))
                self.rec.log(f"particles/{r}/pose", rr.Points2D(
                    poses[i:i + 1, :2], radii=rr.Radius.ui_points(5.0), colors=[255, 160, 40], draw_order=40.0))
                self._title(f"particles/{r}", f"particle {int(i)}, weight {w[i]:.3f}", pf.grids.resolution)
                self.rec.log(f"particles/{r}/info", rr.TextDocument(
                    f"rank {r}: particle {int(i)}, weight {w[i]:.4f}, accumulated log weight {pf.acc[i]:.2f}"))

    def finish(self, pf, scan_index, stamp, prob=None, origin=None, resolution=None) -> None:
        """The final map (re-integrated along the best path) and the whole best path, at the last scan."""
        rr = self.rr
        if pf.updates == 0:
            return
        self._time(scan_index, stamp)
        best = pf.best()
        self.rec.log("world/best/path", rr.LineStrips2D([self._path(pf.tree, pf.nodes[best])],
                                                        colors=[255, 40, 40], radii=0.03, draw_order=35.0))
        if self.odom:
            self.rec.log("world/odometry/path", rr.LineStrips2D([np.array(self.odom)], colors=[120, 120, 120],
                                                                radii=0.03, draw_order=10.0))
        if prob is not None:
            self.rec.log("world/map", rr.Clear(recursive=False))
            self._log_map("world/final_map", prob, origin, resolution)

    def close(self) -> None:
        _close(self.rec, self.spawn)


def log_compare(rrd: str | None, spawn: bool, panels) -> None:
    """``rbpf compare`` in Rerun: one 2D view per map, side by side. ``panels``: list of
    (name, prob, origin, resolution, trajectory xy (M, 2))."""
    import rerun as rr
    import rerun.blueprint as rrb

    rec = rr.RecordingStream("rbpf-compare")
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    _set_sinks(rr, rec, spawn, rrd)
    colours = [[20, 150, 60], [220, 40, 40], [30, 120, 230]]
    for i, (name, prob, origin, res, xy) in enumerate(panels):
        rec.log(name, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        png, factor, _ = map_png(prob, 0)
        rec.log(f"{name}/map", rr.EncodedImage(contents=png, media_type="image/png", draw_order=-10.0),
                rr.Transform3D(translation=[float(origin[0]), float(origin[1]), 0.0], scale=[res, res, 1.0]),
                static=True)
        rec.log(f"{name}/path", rr.LineStrips2D([np.asarray(xy)[:, :2]], colors=colours[i % 3], radii=0.04),
                static=True)
    views = [rrb.Spatial2DView(origin="/", contents=f"/{name}/**", name=name) for name, *_ in panels]
    rec.send_blueprint(rrb.Blueprint(rrb.Horizontal(*views)))
    _close(rec, spawn)
