"""2D pose algebra, the one place it is written: poses (x, y, theta), theta wrapped to [-pi, pi)."""

import math

import numpy as np


def wrap(a):
    """Angle(s) wrapped to [-pi, pi) (floats or arrays)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def relative(a, b) -> np.ndarray:
    """The pose of b in the frame of a: a^-1 (+) b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap(b[2] - a[2])])


def relative_many(a, b) -> np.ndarray:
    """:func:`relative` row by row: (N, 3) poses b in the frames of (N, 3) poses a."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap(b[:, 2] - a[:, 2])], axis=1)


def compose(a, d) -> np.ndarray:
    """a (+) d: the pose d, given in the frame of a, in the frame a is given in."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], wrap(a[2] + d[2])])


def inverse(a) -> np.ndarray:
    """a^-1, so that compose(a, inverse(a)) is the identity."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], wrap(-a[2])])
