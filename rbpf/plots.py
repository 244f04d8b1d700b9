"""Figures for a user: the relation errors of a trajectory (``rbpf eval --plot``), the map with its
trajectory (``trajectory.png``) and ``rbpf compare``'s panels.

matplotlib (Agg, no display) draws them; written atomically like every output."""

from __future__ import annotations

import numpy as np

from rbpf.outputs import atomic_open

WORST = 5       # relations marked by name


def relation_plot(path, t1, t2, te, re, summary: dict, title: str = "") -> str:
    """A PNG at ``path``: each relation's translational and rotational error against the time of its later
    scan (seconds from the first), the mean as a dashed line, the ``WORST`` largest translational errors
    circled and listed with their stamps, and a histogram of the translational errors. Returns the figure's title
    (the figures in it are ``summary``'s, as ``rbpf eval`` prints them)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = np.nanmin(np.concatenate([t1, t2])) if t1.size else 0.0
    later = np.fmax(t1, t2) - t0
    head = (f"{summary['matched']} relations: translation {summary['trans_mean']:.4f} +- {summary['trans_std']:.4f} m,"
            f" rotation {summary['rot_mean']:.4f} +- {summary['rot_std']:.4f} deg")
    full = f"{title}\n{head}" if title else head
    fig, axes = plt.subplots(3, 1, figsize=(12, 9), constrained_layout=True)
    ax = axes[0]
    ax.scatter(later, te, s=4, c="tab:blue", label="relation")
    ax.axhline(summary["trans_mean"], ls="--", c="k", lw=1, label=f"mean {summary['trans_mean']:.4f} m")
    worst = np.argsort(-te)[:WORST]
    ax.scatter(later[worst], te[worst], s=30, facecolors="none", edgecolors="tab:red", label=f"worst {WORST}")
    listing = "\n".join(f"{t1[k]:.6f} -> {t2[k]:.6f}: {te[k]:.3f} m, {re[k]:.2f} deg" for k in worst)
    ax.set_ylabel("translational error (m)")
    ax.set_xlabel("time of the later scan (s from the first)")
    ax.legend(loc="upper left", fontsize=8)
    ax = axes[1]
    ax.scatter(later, re, s=4, c="tab:green", label="relation")
    ax.axhline(summary["rot_mean"], ls="--", c="k", lw=1, label=f"mean {summary['rot_mean']:.4f} deg")
    ax.set_ylabel("rotational error (deg)")
    ax.set_xlabel("time of the later scan (s from the first)")
    ax.legend(loc="upper left", fontsize=8)
    ax = axes[2]
    ax.hist(te, bins=60, color="tab:blue")
    ax.axvline(summary["trans_mean"], ls="--", c="k", lw=1)
    ax.set_xlabel("translational error (m)")
    ax.set_ylabel("relations")
    ax.text(0.995, 0.95, "worst (relation stamps):\n" + listing, transform=ax.transAxes, ha="right", va="top",
            fontsize=7, family="monospace", bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "0.7"})
    fig.suptitle(full, fontsize=11)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)
    return full


def _nice_length(span: float) -> float:
    """A round length (1, 2 or 5 x 10^k metres) near a fifth of ``span``."""
    target = max(span / 5.0, 1e-3)
    k = 10.0 ** np.floor(np.log10(target))
    return float(min((m * k for m in (1.0, 2.0, 5.0, 10.0)), key=lambda v: abs(v - target)))


# a map drawn in a figure is first reduced to at most this many cells a side (walls kept: the block's most
# occupied cell): a figure shows no more, and matplotlib would turn every cell of a map of a large building
# into RGBA floats
DRAW_MAX_CELLS = 2400


def _draw_map(ax, prob, origin, resolution, limits=None):
    """The map in map_server's trinary look (free white, occupied black, unknown grey) with axes in metres."""
    from rbpf.outputs import trinary_image
    from rbpf.viz import downsample_max

    factor = max(1, int(np.ceil(max(prob.shape) / DRAW_MAX_CELLS)))
    prob = downsample_max(prob, factor)
    resolution = resolution * factor
    h, w = prob.shape
    extent = (origin[0], origin[0] + w * resolution, origin[1], origin[1] + h * resolution)
    _raster(ax, np.repeat(trinary_image(prob)[:, :, None], 3, axis=2), extent)
    x0, x1, y0, y1 = limits if limits is not None else extent
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return x1 - x0


def _raster(ax, rgb, extent) -> None:
    """An image under the axes' lines: ``rgb`` (H, W, 3) uint8, top row first, covering ``extent`` (x0, x1, y0,
    y1) in data units. :func:`_save` paints it into the figure's pixels itself: matplotlib's own image path
    keeps several float64 planes of the figure's size (about 190 MB for a 1560 x 1660 pixel figure, whatever
    the map's size)."""
    ax.set_aspect("equal")
    ax.patch.set_alpha(0.0)                 # the axes drawn transparent over the picture
    ax.figure.__dict__.setdefault("_rbpf_rasters", []).append((ax, np.ascontiguousarray(rgb, dtype=np.uint8),
                                                                 tuple(float(v) for v in extent)))


def _paint(rgba, rasters) -> np.ndarray:
    """The figure's pixels ``rgba`` ((H, W, 4) uint8, top row first, straight alpha) over a white page with
    each raster drawn into its axes (nearest cell at each pixel's centre): (H, W, 3) uint8."""
    height = rgba.shape[0]
    page = np.full(rgba.shape[:2] + (3,), 255, dtype=np.uint8)
    for ax, img, (ex0, ex1, ey0, ey1) in rasters:
        box = ax.get_window_extent()
        c0, c1 = max(int(np.floor(box.x0)), 0), min(int(np.ceil(box.x1)), rgba.shape[1])
        r0, r1 = max(height - int(np.ceil(box.y1)), 0), min(height - int(np.floor(box.y0)), height)
        if c1 <= c0 or r1 <= r0:
            continue
        inv = ax.transData.inverted()
        xs = inv.transform(np.stack([np.arange(c0, c1) + 0.5, np.full(c1 - c0, box.y0)], axis=1))[:, 0]
        ys = inv.transform(np.stack([np.full(r1 - r0, box.x0), height - (np.arange(r0, r1) + 0.5)], axis=1))[:, 1]
        h, w = img.shape[:2]
        j = np.floor((xs - ex0) / (ex1 - ex0) * w).astype(np.int64)
        i = np.floor((ey1 - ys) / (ey1 - ey0) * h).astype(np.int64)
        cols, rows = np.nonzero((j >= 0) & (j < w))[0], np.nonzero((i >= 0) & (i < h))[0]
        if cols.size and rows.size:
            page[r0 + rows[:, None], c0 + cols[None, :]] = img[i[rows][:, None], j[cols][None, :]]
    for r in range(0, height, 128):         # in bands of rows: a few MB of floats at a time
        band = rgba[r:r + 128]
        alpha = band[..., 3:].astype(np.float32) / 255.0
        out = band[..., :3] * alpha + page[r:r + 128] * (1.0 - alpha)
        page[r:r + 128] = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    return page


def _scale_bar(ax, span):
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    length = _nice_length(span)
    label = f"{length:g} m"
    ax.add_artist(AnchoredSizeBar(ax.transData, length, label, "lower right", pad=0.5, color="black",
                                  frameon=True, size_vertical=length / 40.0))


def _save(fig, path, dpi):
    """The figure as a PNG at ``path``, its rasters (:func:`_raster`) painted under its lines."""
    import matplotlib.pyplot as plt

    from rbpf.outputs import write_png

    rasters = fig.__dict__.pop("_rbpf_rasters", [])
    fig.patch.set_alpha(0.0)
    fig.set_dpi(dpi)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    write_png(path, _paint(rgba, rasters))
    plt.close(fig)


def _map_figure(prob, origin, resolution):
    """A figure of the map alone, axes in metres, at most 1600 pixels wide: (fig, ax, span in metres)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = prob.shape
    aspect = h / max(w, 1)
    fig, ax = plt.subplots(figsize=(12.0, float(np.clip(12.0 * aspect, 4.0, 14.0)) + 0.8), constrained_layout=True)
    return fig, ax, _draw_map(ax, prob, origin, resolution)


def _finish_map_figure(fig, ax, span, title, path) -> None:
    _scale_bar(ax, span)
    ax.legend(loc="upper right", fontsize=9)
    ax.set_title(title, fontsize=10)
    _save(fig, path, dpi=130)


def trajectory_plot(path, prob, origin, resolution, paths, title: str) -> None:
    """A PNG at ``path``: the map with each of ``paths`` ((label, (N, 2+) xy, colour, line width)) over it,
    axes in metres, a scale bar and a legend; at most 1600 pixels wide."""
    fig, ax, span = _map_figure(prob, origin, resolution)
    for label, xy, colour, width in paths:
        xy = np.asarray(xy)
        if xy.shape[0]:
            ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=width, label=label)
            ax.plot(xy[:1, 0], xy[:1, 1], "o", color=colour, ms=4)
    _finish_map_figure(fig, ax, span, title, path)


def compare_figure(path, panels, overlay_rgb, extent, limits, colours) -> list:
    """A PNG at ``path``: one panel per estimate (``panels``: (name, prob, origin, resolution, xy, title)),
    all with the same limits (``limits``: x0, x1, y0, y1 in metres), then the overlay of their walls
    (``overlay_rgb``, row 0 = lowest y, covering ``extent``) with every path; at most 1600 pixels wide.
    Returns the panels' titles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    n = len(panels) + 1
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    x0, x1, y0, y1 = limits
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    pw = 6.0
    fig, axes = plt.subplots(rows, cols, figsize=(pw * cols, rows * (pw * float(np.clip(aspect, 0.3, 2.0)) + 0.9)),
                             constrained_layout=True, squeeze=False)
    titles = []
    for ax, (name, prob, origin, res, xy, title) in zip(axes.flat, panels):
        span = _draw_map(ax, prob, origin, res, limits)
        xy = np.asarray(xy)
        if xy.shape[0]:
            ax.plot(xy[:, 0], xy[:, 1], color=colours[name], lw=0.7, label=f"{name} path")
        _scale_bar(ax, span)
        ax.legend(loc="upper right", fontsize=8)
        ax.set_title(title, fontsize=9)
        titles.append(title)
    ax = axes.flat[len(panels)]
    _raster(ax, overlay_rgb[::-1], extent)
    for name, _, _, _, xy, _ in panels:
        xy = np.asarray(xy)
        if xy.shape[0]:
            ax.plot(xy[:, 0], xy[:, 1], color=colours[name], lw=0.5)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(handles=[Line2D([], [], color=colours[p[0]], lw=3, label=f"{p[0]} walls and path") for p in panels],
              loc="upper right", fontsize=8)
    title = "overlay: each map's occupied cells in its colour (darker where they agree)"
    ax.set_title(title, fontsize=9)
    titles.append(title)
    for extra in list(axes.flat)[n:]:
        extra.set_visible(False)
    dpi = min(130.0, 1600.0 / (pw * cols))
    _save(fig, path, dpi=dpi)
    return titles


def residual_plot(path, prob, origin, resolution, hx, hy, nx, ny, title: str) -> None:
    """A PNG at ``path``: the map with the points ``(hx, hy)`` (red) and ``(nx, ny)`` (blue) over it."""
    fig, ax, span = _map_figure(prob, origin, resolution)
    ax.plot(hx, hy, ".", color="tab:red", ms=2, label=f"readings the map explains worst ({len(hx)})")
    ax.plot(nx, ny, ".", color="tab:blue", ms=2, label=f"no-returns through a wall of the map ({len(nx)})")
    _finish_map_figure(fig, ax, span, title, path)
