"""The odometry motion model (Probabilistic Robotics 5.4) with GMapping's noise parameters.

An odometry increment between poses a and b is (rot1, trans, rot2): turn, drive straight, turn. Driving
backwards is read as a negative translation (so a reversing robot does not look like a half turn). The
noise standard deviations are
    rot1:  stt |rot1| + srt |trans|        trans: srr |trans| + str (|rot1| + |rot2|)
    rot2:  stt |rot2| + srt |trans|
with the parameters as GMapping's motion model applies them (srr: translation from translation, str:
translation from rotation, srt: rotation from translation, stt: rotation from rotation; its ROS
documentation swaps the descriptions of srt and str, its code does this), and a small floor so a standing
robot still has a proper density.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

SIGMA_FLOOR = 1e-3


@njit(cache=True, inline="always")
def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def decompose(ax, ay, at, bx, by, bt):
    """(rot1, trans, rot2) taking pose a to pose b."""
    dx = bx - ax
    dy = by - ay
    trans = math.sqrt(dx * dx + dy * dy)
    dth = wrap(bt - at)
    if trans < 1e-9:
        return 0.0, 0.0, dth
    rot1 = wrap(math.atan2(dy, dx) - at)
    if abs(rot1) > 0.5 * math.pi:      # backwards
        rot1 = wrap(rot1 - math.pi)
        trans = -trans
    return rot1, trans, wrap(dth - rot1)


@njit(cache=True, inline="always")
def sigmas(rot1, trans, rot2, srr, srt, str_, stt):
    s1 = stt * abs(rot1) + srt * abs(trans) + SIGMA_FLOOR
    st = srr * abs(trans) + str_ * (abs(rot1) + abs(rot2)) + SIGMA_FLOOR
    s2 = stt * abs(rot2) + srt * abs(trans) + SIGMA_FLOOR
    return s1, st, s2


@njit(cache=True, inline="always")
def apply(x, y, t, rot1, trans, rot2):
    a = t + rot1
    return x + trans * math.cos(a), y + trans * math.sin(a), wrap(a + rot2)


@njit(cache=True, inline="always")
def log_density(px, py, pt, qx, qy, qt, rot1, trans, rot2, srr, srt, str_, stt):
    """log p(q | p, odometry increment), up to a constant that depends only on the increment."""
    s1, st, s2 = sigmas(rot1, trans, rot2, srr, srt, str_, stt)
    h1, ht, h2 = decompose(px, py, pt, qx, qy, qt)
    # compare as the same direction of travel
    if (ht < 0.0) != (trans < 0.0) and abs(ht) > 1e-9:
        h1 = wrap(h1 + math.pi)
        ht = -ht
        h2 = wrap(h2 - math.pi)
    e1 = wrap(h1 - rot1) / s1
    et = (ht - trans) / st
    e2 = wrap(h2 - rot2) / s2
    return -0.5 * (e1 * e1 + et * et + e2 * e2)


@njit(cache=True, parallel=True)
def sample(poses, rot1, trans, rot2, noise, srr, srt, str_, stt):
    """New poses (N, 3): each pose moved by the increment perturbed with ``noise`` (N, 3) standard normals."""
    n = poses.shape[0]
    out = np.empty_like(poses)
    s1, st, s2 = sigmas(rot1, trans, rot2, srr, srt, str_, stt)
    for k in prange(n):
        x, y, t = apply(poses[k, 0], poses[k, 1], poses[k, 2], rot1 + s1 * noise[k, 0], trans + st * noise[k, 1],
                        rot2 + s2 * noise[k, 2])
        out[k, 0] = x
        out[k, 1] = y
        out[k, 2] = t
    return out


def increment(a, b):
    """Odometry increment (rot1, trans, rot2) from pose a to pose b (numpy arrays)."""
    return decompose(float(a[0]), float(a[1]), float(a[2]), float(b[0]), float(b[1]), float(b[2]))
