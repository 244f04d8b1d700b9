"""The odometry motion model (Probabilistic Robotics 5.4) with GMapping's noise parameters.

An odometry increment between poses a and b is (rot1, trans, rot2): turn, drive straight, turn. Driving
backwards is read as a negative translation (so a reversing robot does not look like a half turn). The
noise standard deviations are
    rot1:  stt |rot1| + srt |trans|        trans: srr |trans| + str (|rot1| + |rot2|)
    rot2:  stt |rot2| + srt |trans|
with the parameters as GMapping's motion model applies them (srr: translation from translation, str:
translation from rotation, srt: rotation from translation, stt: rotation from rotation; its ROS
documentation swaps the descriptions of srt and str, its code does this), and a floor added to each
(``fxy`` to the translations, ``fth`` to the rotations): SIGMA_FLOOR by default, so a standing robot still has
a proper density; without odometry (``odometry = "none"``) the increment is a constant-velocity prediction,
and the floors are its error per update (``cvSigmaXY``, ``cvSigmaTheta``).

Two forms, ``motionModel`` in the config:
- ``"local"`` (default): the increment is (forward, left, turn) in the frame of the previous pose, each with
  an independent Gaussian error, as GMapping samples:
      forward: srr |dx| + str |dth| + 0.3 srr |dy|     left: srr |dy| + str |dth| + 0.3 srr |dx|
      turn:    stt |dth| + srt sqrt(dx^2 + dy^2)
- ``"pr"``: Probabilistic Robotics 5.4's (rot1, trans, rot2) with the sigmas above. It is degenerate when the
  robot turns in place: rot1 is then the direction of a few millimetres of translation, known to
  stt |rot1|, so a scan-match mode 2 cm to the side is hundreds of standard deviations off (tested) and
  the proposal discards it, and the samples spread along one line only. The local form is the filter's
  (docs/design.md has the comparison); "pr" stays for the tests of the model.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from rbpf import poses

SIGMA_FLOOR = 1e-3
PR = 0         # Probabilistic Robotics 5.4: (rot1, trans, rot2)
LOCAL = 1      # robot-frame (forward, left, turn) Gaussian, as GMapping samples
LATERAL = 0.3  # the local model's cross-coupling: x noise from y motion and back, x LATERAL x srr
MODELS = {"pr": PR, "local": LOCAL}


# the angle wrap of rbpf.poses, compiled for the kernels (one rule, one source)
wrap = njit(cache=True, inline="always")(poses.wrap)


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
def sigmas(rot1, trans, rot2, srr, srt, str_, stt, fxy=SIGMA_FLOOR, fth=SIGMA_FLOOR):
    s1 = stt * abs(rot1) + srt * abs(trans) + fth
    st = srr * abs(trans) + str_ * (abs(rot1) + abs(rot2)) + fxy
    s2 = stt * abs(rot2) + srt * abs(trans) + fth
    return s1, st, s2


@njit(cache=True, inline="always")
def apply(x, y, t, rot1, trans, rot2):
    a = t + rot1
    return x + trans * math.cos(a), y + trans * math.sin(a), wrap(a + rot2)


@njit(cache=True, inline="always")
def local_delta(ax, ay, at, bx, by, bt):
    """Pose b in the frame of pose a: (forward, left, turn)."""
    c = math.cos(at)
    s = math.sin(at)
    dx = bx - ax
    dy = by - ay
    return c * dx + s * dy, -s * dx + c * dy, wrap(bt - at)


@njit(cache=True, inline="always")
def local_sigmas(dx, dy, dth, srr, srt, str_, stt, fxy=SIGMA_FLOOR, fth=SIGMA_FLOOR):
    """Standard deviations of the robot-frame increment (forward, left, turn)."""
    sxy = LATERAL * srr
    sx = srr * abs(dx) + str_ * abs(dth) + sxy * abs(dy) + fxy
    sy = srr * abs(dy) + str_ * abs(dth) + sxy * abs(dx) + fxy
    sth = stt * abs(dth) + srt * math.sqrt(dx * dx + dy * dy) + fth
    return sx, sy, sth


@njit(cache=True, inline="always")
def log_density(px, py, pt, qx, qy, qt, inc, noise):
    """log p(q | p, odometry increment), up to a constant that depends only on the increment. ``inc``: the
    increment (i0, i1, i2) in the form of the model; ``noise``: (srr, srt, str, stt, model, fxy, fth), the
    noise parameters, the model (LOCAL or PR) and the floors (:func:`noise`)."""
    i0, i1, i2 = inc
    srr, srt, str_, stt, model, fxy, fth = noise
    if model == LOCAL:
        sx, sy, sth = local_sigmas(i0, i1, i2, srr, srt, str_, stt, fxy, fth)
        hx, hy, ht = local_delta(px, py, pt, qx, qy, qt)
        ex = (hx - i0) / sx
        ey = (hy - i1) / sy
        et = wrap(ht - i2) / sth
        return -0.5 * (ex * ex + ey * ey + et * et)
    rot1, trans, rot2 = i0, i1, i2
    s1, st, s2 = sigmas(rot1, trans, rot2, srr, srt, str_, stt, fxy, fth)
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


def noise(srr, srt, str_, stt, model, fxy=SIGMA_FLOOR, fth=SIGMA_FLOOR):
    """The motion noise as :func:`log_density` takes it: one tuple, typed the same whatever the caller passed."""
    return (float(srr), float(srt), float(str_), float(stt), int(model), float(fxy), float(fth))


@njit(cache=True, parallel=True)
def sample_each(poses, inc, noise, srr, srt, str_, stt, model, fxy, fth):
    """New poses (N, 3): each pose moved by its own increment (``inc`` (N, 3), in the form of ``model``)
    perturbed with ``noise`` (N, 3) standard normals."""
    n = poses.shape[0]
    out = np.empty_like(poses)
    for k in prange(n):
        if model == LOCAL:
            sx, sy, sth = local_sigmas(inc[k, 0], inc[k, 1], inc[k, 2], srr, srt, str_, stt, fxy, fth)
            dx = inc[k, 0] + sx * noise[k, 0]
            dy = inc[k, 1] + sy * noise[k, 1]
            c = math.cos(poses[k, 2])
            s = math.sin(poses[k, 2])
            out[k, 0] = poses[k, 0] + c * dx - s * dy
            out[k, 1] = poses[k, 1] + s * dx + c * dy
            out[k, 2] = wrap(poses[k, 2] + inc[k, 2] + sth * noise[k, 2])
        else:
            s1, st, s2 = sigmas(inc[k, 0], inc[k, 1], inc[k, 2], srr, srt, str_, stt, fxy, fth)
            x, y, t = apply(poses[k, 0], poses[k, 1], poses[k, 2], inc[k, 0] + s1 * noise[k, 0],
                            inc[k, 1] + st * noise[k, 1], inc[k, 2] + s2 * noise[k, 2])
            out[k, 0] = x
            out[k, 1] = y
            out[k, 2] = t
    return out


def increment(a, b, model=0):
    """Odometry increment from pose a to pose b (numpy arrays): (rot1, trans, rot2) for the PR model,
    (forward, left, turn) in a's frame for the local one."""
    if model == LOCAL:
        return local_delta(float(a[0]), float(a[1]), float(a[2]), float(b[0]), float(b[1]), float(b[2]))
    return decompose(float(a[0]), float(a[1]), float(a[2]), float(b[0]), float(b[1]), float(b[2]))
