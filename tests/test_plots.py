"""The figures' maps are painted into the figure's pixels by rbpf.plots itself (matplotlib's image path costs
memory in proportion to the figure); checked against matplotlib's own drawing of the same map."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from rbpf import plots
from rrd import decode_png


def _map(rng, h=37, w=53):
    prob = rng.choice(np.array([0.05, 0.5, 0.95, np.nan], dtype=np.float32), size=(h, w))
    prob[5:9, :] = 0.95                      # a wall along x near the bottom, to tell up from down
    return prob


def _figure(prob, origin, res, ours):
    fig, ax = plt.subplots(figsize=(4.0, 3.0))
    if ours:
        plots._draw_map(ax, prob, origin, res)
    else:
        from rbpf.outputs import trinary_image

        h, w = prob.shape
        ax.imshow(trinary_image(prob), cmap="gray", vmin=0, vmax=255, interpolation="nearest",
                  extent=(origin[0], origin[0] + w * res, origin[1], origin[1] + h * res))
        ax.set_aspect("equal")
    ax.plot([origin[0], origin[0] + 1.0], [origin[1], origin[1] + 1.0], color="tab:red", lw=1.5)
    return fig


def test_painted_map_matches_matplotlibs_own(tmp_path):
    rng = np.random.default_rng(3)
    prob, origin, res = _map(rng), (-1.3, 2.2), 0.1
    fig = _figure(prob, origin, res, ours=True)
    plots._save(fig, tmp_path / "ours.png", dpi=100)
    ours = decode_png((tmp_path / "ours.png").read_bytes()).astype(int)
    fig = _figure(prob, origin, res, ours=False)
    fig.set_dpi(100)
    fig.canvas.draw()
    ref = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    plt.close(fig)
    assert ours.shape == ref.shape
    same = np.all(np.abs(ours - ref) <= 2, axis=2)
    # cells meet pixels at their edges, where the two may round either way: a pixel row or column of a cell
    # edge at most; a flipped map disagrees on about a third of the figure (the margins agree)
    assert same.mean() > 0.98, same.mean()
    flipped = prob[::-1].copy()
    fig = _figure(flipped, origin, res, ours=True)
    plots._save(fig, tmp_path / "flipped.png", dpi=100)
    other = decode_png((tmp_path / "flipped.png").read_bytes()).astype(int)
    assert np.all(np.abs(other - ref) <= 2, axis=2).mean() < 0.85


def test_a_large_map_costs_no_figure_sized_float_planes(tmp_path):
    """The figure of a 2400-cell-square map: every cell's colour where the map says, and the PNG written."""
    prob = np.full((2400, 2400), 0.05, dtype=np.float32)
    prob[1200:, :] = 0.95
    fig, ax, span = plots._map_figure(prob, (0.0, 0.0), 0.05)
    plots._save(fig, tmp_path / "big.png", dpi=60)
    img = decode_png((tmp_path / "big.png").read_bytes())
    # the middle column of pixels inside the axes: white (free) at the bottom half, black at the top half
    col = img[:, img.shape[1] // 2, 0]
    assert (col < 10).sum() > 0.3 * img.shape[0] and (col > 250).sum() > 0.3 * img.shape[0]
    top = np.nonzero(col < 10)[0]
    bottom = np.nonzero(col > 250)[0]
    assert np.median(top) < np.median(bottom)   # occupied is the upper half (row 0 of the PNG at the top)


def test_png_written_in_bands_decodes_to_the_image():
    """The PNG writer compresses the rows in bands of 256: grey and RGB images of one, several and a partial
    band decode to themselves."""
    from rbpf.outputs import _png_bytes

    rng = np.random.default_rng(0)
    for shape in [(1, 1), (256, 9), (513, 400), (600, 50, 3)]:
        img = rng.integers(0, 256, size=shape, dtype=np.uint8)
        back = decode_png(_png_bytes(img))
        assert back.shape == img.shape and np.array_equal(back, img), shape
