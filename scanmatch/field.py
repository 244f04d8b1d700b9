"""The likelihood field of an occupancy window (Probabilistic Robotics 6.4), built densely.

The filter never builds it per update (see :mod:`scanmatch.score`, which evaluates the same field lazily
at beam end points); it is here for the correlative search over a window and as the reference the lazy
evaluation is tested against.
"""

import math

import numpy as np
from numba import njit


@njit(cache=True)
def nearest_distance(occupied, points_x, points_y, kernel):
    """For each cell (r, c) of the window, the distance from points (points_x[r, c], points_y[r, c]) in cell
    units to the nearest occupied cell's point within ``kernel`` cells (inf if none)."""
    h, w = occupied.shape
    out = np.full((h, w), np.inf)
    for r in range(h):
        for c in range(w):
            best = np.inf
            for dr in range(-kernel, kernel + 1):
                for dc in range(-kernel, kernel + 1):
                    rr = r + dr
                    cc = c + dc
                    if rr < 0 or cc < 0 or rr >= h or cc >= w or not occupied[rr, cc]:
                        continue
                    d = (points_x[rr, cc] - (c + 0.5)) ** 2 + (points_y[rr, cc] - (r + 0.5)) ** 2
                    if d < best:
                        best = d
            out[r, c] = math.sqrt(best)
    return out


def likelihood_field(occupied: np.ndarray, resolution: float, sigma: float, max_dist: float | None = None):
    """exp(-d^2 / sigma) of the distance d (m) from each cell centre to the nearest occupied cell centre,
    0 where d exceeds ``max_dist``. Exact Euclidean distance transform (scipy)."""
    from scipy.ndimage import distance_transform_edt

    occ = np.asarray(occupied, dtype=bool)
    if not occ.any():
        return np.zeros(occ.shape)
    d = distance_transform_edt(~occ) * resolution
    f = np.exp(-(d * d) / sigma)
    if max_dist is not None:
        f[d > max_dist] = 0.0
    return f
