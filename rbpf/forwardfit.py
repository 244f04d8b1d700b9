"""The beam model's parameters fitted to a log by expectation maximisation (``rbpf.forward``)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rbpf.forwardmodel import EM_PASSES, SIGMA_FLOOR, BeamModel


@njit(cache=True)
def _em_step(z, noret, dist, count, model):
    """One expectation step of ``fit_model``: the sums of the causes' responsibilities over the beams and the
    weighted sums the maximisation needs, in one pass (numbered as the returned array)."""
    w_hit, w_short, w_max, w_rand, sigma, lam, z_max, p_ret = model
    out = np.zeros(8)      # hit, pass, short, max, rand, hit * (z - d)^2, short * z, return trials
    norm_hit = 1.0 / (sigma * 2.5066282746310002)
    depth = dist.shape[1]
    ph = np.empty(depth)
    for b in range(z.shape[0]):
        zb = z[b]
        p_short = p_rand = p_max = p_pass = 0.0
        tot = 0.0
        ret = p_ret
        for k in range(depth):
            ph[k] = 0.0
            if not noret[b] and math.isfinite(dist[b, k]):
                e = (zb - dist[b, k]) / sigma
                ph[k] = w_hit * ret * math.exp(-0.5 * e * e) * norm_hit
            tot += ph[k]
            ret *= 1.0 - p_ret
        first = dist[b, 0]
        if noret[b]:
            p_max = w_max
            p_pass = w_hit * (1.0 - p_ret) ** count[b]
        else:
            p_rand = w_rand / z_max
            if zb < first:
                norm = 1.0 - math.exp(-lam * first) if math.isfinite(first) else 1.0
                p_short = w_short * lam * math.exp(-lam * zb) / max(norm, 1e-12)
        tot = max(tot + p_short + p_rand + p_max + p_pass, 1e-300)
        for k in range(depth):
            r = ph[k] / tot
            out[0] += r
            if r > 0.0:
                out[5] += r * (zb - dist[b, k]) ** 2
            out[7] += r * (k + 1)
        out[1] += p_pass / tot
        out[2] += p_short / tot
        out[3] += p_max / tot
        out[4] += p_rand / tot
        out[6] += p_short / tot * zb
        out[7] += p_pass / tot * count[b]
    return out


def fit_model(z, noret, dist, count, z_max, res, passes=EM_PASSES, start=BeamModel()) -> BeamModel:
    """The mixture fitted by expectation maximisation (Probabilistic Robotics Table 6.2) to the readings ``z``
    given the distances ``dist`` (B, K) of the first K occupied cells along each beam (inf beyond) and the
    number ``count`` of occupied cells it crosses. The causes: the return of the k-th occupied cell, a short
    reading, a random one, a no-return from a dropout or from a beam that passed every occupied cell. The hit
    Gaussian's sigma at least SIGMA_FLOOR cells, the return probability within [0.5, 0.999]."""
    m = start._replace(z_max=float(z_max))
    z = np.ascontiguousarray(z, dtype=np.float64)
    noret = np.ascontiguousarray(noret, dtype=np.bool_)
    dist = np.ascontiguousarray(dist, dtype=np.float64)
    count = np.ascontiguousarray(count, dtype=np.int64)
    n = float(z.shape[0])
    for _ in range(passes):
        s_hit, s_pass, s_short, s_max, s_rand, s_sq, s_z, trials = _em_step(z, noret, dist, count, m.as_tuple())
        w = np.array([s_hit + s_pass, s_short, s_max, s_rand]) / n
        w = np.maximum(w, 1e-4)
        w /= w.sum()
        sigma = math.sqrt(s_sq / s_hit) if s_hit > 0 else m.sigma
        sigma = max(sigma, SIGMA_FLOOR * res)
        lam = s_short / max(s_z, 1e-9) if s_short > 0 else m.lam
        p_ret = min(max(s_hit / trials, 0.5), 0.999) if trials > 0 else m.p_ret
        m = BeamModel(float(w[0]), float(w[1]), float(w[2]), float(w[3]), float(sigma), float(lam), float(z_max),
                      float(p_ret))
    return m
