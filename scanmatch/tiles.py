"""The tiled grid layout shared by the mapper (writer) and the scan matcher (reader).

A map is cut into square tiles of ``T = 2**shift`` cells. All tiles live in one pool, a uint8 array of
shape ``(M, T, T, NCH)``; a map (one particle's) is a table of tile ids, an int32 array ``(TY, TX)`` whose
entry -1 means "never observed". Table entry ``[ty, tx]`` holds the cells with global indices
``i in [(tx + tox) * T, (tx + tox + 1) * T)`` and ``j`` likewise with ``ty + toy``; cell ``(i, j)`` covers
``[i * res, (i + 1) * res) x [j * res, (j + 1) * res)`` in world metres, so the grid grows in every direction
by moving the table's origin ``(tox, toy)`` (in tiles).

The five bytes of a cell: ``HITS`` and ``VISITS``, the counting model's counters (at most VISITS_MAX: a cell
visited more often has both halved, which keeps their ratio to within a count); ``MX`` and ``MY``, the mean
hit point's offset from the cell's lower-left corner in 1/QSCALE of a cell (a running mean, rounded), so the
mean hit point is ``((i + MX / QSCALE) * res, (j + MY / QSCALE) * res)`` (:func:`mean_xy`; 1/255 of a 5 cm
cell is 0.2 mm); ``STATE``, the scan matcher's occupancy state of the cell (:func:`occupancy_state` of its
counters, kept up to date by the mapper), so the matcher tests cells against it instead of dividing hits by
visits for every cell it looks at, and finds the mean hit point in the bytes beside it. The top bit of STATE
is the mapper's mark while it integrates a scan (see rbpf.mapper); no reader sees it set. 5 bytes a cell
instead of the 16 of float32 counters and sums. The log-odds of occupancy, which the scan matcher never reads,
live beside the pool in a float32 array ``(M, T, T)`` for the maps that keep them (``(0, T, T)`` for those
that do not).
"""

from collections import namedtuple

import numpy as np
from numba import njit

# One map as the kernels read it: the tile pool, the cells' occupancy states (the pool's STATE bytes, or a
# patch's), the map's table of tile ids (a stack of tables, one a map, where a kernel reads many maps), the
# table's origin in tiles, log2 of the tile side, and the cell size in metres.
Grid = namedtuple("Grid", ["pool", "st", "table", "tox", "toy", "shift", "res"])

HITS, VISITS, MX, MY, STATE = 0, 1, 2, 3, 4
NCH = 5
QSCALE = 255.0          # MX, MY: each offset in 1/QSCALE of a cell, 0 to QSCALE in one byte (0.2 mm at 5 cm)
VISITS_MAX = 255        # one byte each for HITS and VISITS
MARK = 0x80             # the top bit of STATE: the mapper's mark (the states are 0, 1 and 2)


@njit(cache=True, inline="always")
def mean_xy(i, j, mx, my, res):
    """World coordinates (x, y) of the mean hit point of cell (i, j), its MX and MY bytes mx, my."""
    return (i + mx * (1.0 / QSCALE)) * res, (j + my * (1.0 / QSCALE)) * res


@njit(cache=True, inline="always")
def tile_of(table, tox, toy, shift, i, j):
    """Tile id holding global cell (i, j) in this table, or -1."""
    tx = (i >> shift) - tox
    ty = (j >> shift) - toy
    if tx < 0 or ty < 0 or ty >= table.shape[0] or tx >= table.shape[1]:
        return -1
    return table[ty, tx]


@njit(cache=True, inline="always")
def occupancy_state(hits, visits, occ_thr):
    """2: hits / visits above ``occ_thr`` (occupied: a cell a beam end point may match), 1: equal to it (not a
    match, but it blocks a match behind it), 0: below it or never visited."""
    if visits <= 0.0:
        return 0
    r = hits / visits
    if r > occ_thr:
        return 2
    if r >= occ_thr:
        return 1
    return 0


def empty_pool(n_tiles: int, shift: int) -> np.ndarray:
    t = 1 << shift
    return np.zeros((n_tiles, t, t, NCH), dtype=np.uint8)


def empty_log_odds(n_tiles: int, shift: int, log_odds: bool = True) -> np.ndarray:
    """The log-odds beside a pool of ``n_tiles`` tiles, or none (``(0, T, T)``)."""
    t = 1 << shift
    return np.zeros((n_tiles if log_odds else 0, t, t), dtype=np.float32)


def state_of(pool: np.ndarray) -> np.ndarray:
    """The STATE bytes of a pool as an ``(M, T, T)`` array (a view: writing it writes the pool)."""
    return pool[..., STATE]
