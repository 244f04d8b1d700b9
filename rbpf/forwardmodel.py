"""The forward (beam) sensor model of the MAP map (``rbpf.forward``): its mixture, one beam's log-likelihood
from the occupied cells along it, and the layout of a beam's state in the sweeps."""

from __future__ import annotations

import math
from typing import NamedTuple

from numba import njit

SIGMA_FLOOR = 0.5       # the hit Gaussian's standard deviation at least this many cells (the cell's own size)
EM_PASSES = 10
DEPTH = 3              # occupied cells a beam reaches: past the third it counts as absorbed
TOL = 1e-9              # a flip must raise the objective by more than this


class BeamModel(NamedTuple):
    """The beam model's mixture (Probabilistic Robotics 6.3): weights of hit, short, no-return (max) and
    random readings; the hit Gaussian's standard deviation (m); the short readings' rate (1/m); the range of
    the random readings (m); the chance that an occupied cell the beam crosses returns it (the rest pass on
    to the next occupied cell: a cell is a 5 cm square, the surface in it may cover a part of the chord)."""
    w_hit: float = 0.7
    w_short: float = 0.1
    w_max: float = 0.05
    w_rand: float = 0.15
    sigma: float = 0.05
    lam: float = 0.5
    z_max: float = 30.0
    p_ret: float = 0.9

    def as_tuple(self):
        return (float(self.w_hit), float(self.w_short), float(self.w_max), float(self.w_rand), float(self.sigma),
                float(self.lam), float(self.z_max), float(self.p_ret))


@njit(cache=True, inline="always")
def beam_loglik(z, noret, first, hits, through, model):
    """log p(z | m) of one beam from what the map puts along it: ``first`` the distance to the first occupied
    cell (inf: none), ``hits`` = sum over its occupied cells k (in order) of p_ret (1 - p_ret)^(k-1)
    N(z; d_k, sigma) (the reading returned by cell k), ``through`` = (1 - p_ret)^(occupied cells)."""
    w_hit, w_short, w_max, w_rand, sigma, lam, z_max, p_ret = model
    if noret:
        return math.log(w_max + w_hit * through)
    p = w_rand / z_max + w_hit * hits
    if z < first:
        norm = 1.0 if math.isinf(first) else 1.0 - math.exp(-lam * first)
        p += w_short * lam * math.exp(-lam * z) / norm
    return math.log(p)


# a beam's state in one row of 8 float64 (one cache line: a sweep reads it once for every cell it visits): the
# distances of its first DEPTH occupied cells, how many there are, its log-likelihood, its reading, no-return
D0, CNT, LL, Z, NORET = 0, 3, 4, 5, 6
ROW = 8


@njit(cache=True, inline="always")
def _loglik_at(d, cnt, z, noret, model):
    """log-likelihood of a beam whose first ``cnt`` (at most DEPTH) occupied cells lie at distances ``d[:cnt]``."""
    sigma, p_ret = model[4], model[7]
    first = d[0] if cnt > 0 else math.inf
    hits = 0.0
    through = 1.0
    for q in range(cnt):
        if not noret:
            e = (z - d[q]) / sigma
            hits += through * p_ret * math.exp(-0.5 * e * e) / (sigma * 2.5066282746310002)
        through *= 1.0 - p_ret
    return beam_loglik(z, noret, first, hits, through, model)
