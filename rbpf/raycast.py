"""Exact grid traversal of a segment (Amanatides & Woo): every cell the segment passes through, in order."""

import math

from numba import njit


@njit(cache=True, inline="always")
def _crossings(d, c0, c):
    """Along one axis of a segment from c0 (in cell c) with extent d: the segment fraction between two cell
    borders, and the fraction to the first border (inf, inf when the segment does not move on the axis)."""
    if d == 0.0:
        return math.inf, math.inf
    step = abs(1.0 / d)
    return step, ((c + 1 - c0) if d > 0 else (c0 - c)) * step


@njit(cache=True)
def ray_cells(u0, v0, u1, v1, bi, bj):
    """Cells crossed by the segment (u0, v0) -> (u1, v1), coordinates in cell units (cell i covers [i, i+1)).

    Writes the cells into ``bi``/``bj`` from the start cell to the end cell and returns their count,
    ``|di| + |dj| + 1``. The buffers must hold that many entries.
    """
    i = int(math.floor(u0))
    j = int(math.floor(v0))
    ie = int(math.floor(u1))
    je = int(math.floor(v1))
    du = u1 - u0
    dv = v1 - v0
    si = 1 if ie >= i else -1
    sj = 1 if je >= j else -1
    ni = abs(ie - i)
    nj = abs(je - j)
    tdx, tmx = _crossings(du, u0, i)
    tdy, tmy = _crossings(dv, v0, j)
    bi[0] = i
    bj[0] = j
    n = 1
    while ni > 0 or nj > 0:
        if nj == 0 or (ni > 0 and tmx < tmy):
            i += si
            tmx += tdx
            ni -= 1
        else:
            j += sj
            tmy += tdy
            nj -= 1
        bi[n] = i
        bj[n] = j
        n += 1
    return n


def max_cells(length_cells: float) -> int:
    """Buffer size that holds the traversal of any segment of this length (in cells)."""
    return int(2 * math.ceil(length_cells) + 4)
