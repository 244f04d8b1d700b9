"""A 2-D pose graph solved by sparse Gauss-Newton (Konolige et al. 2010, *Efficient sparse pose adjustment*).

Nodes are poses (x, y, theta); an edge (i, j, z, s) says that pose j seen from pose i is z = (dx, dy, dtheta),
with standard deviations s = (sx, sy, stheta). The residual of an edge, in i's frame,

    r = ( R_i^T (t_j - t_i) - z_xy ,  wrap(theta_j - theta_i - z_theta) ) / s

is minimised in the least-squares sense, node 0 held where it is. No robust weight: a loop closure found after
a long drive is hundreds of its standard deviations from the drifted estimate, which a robust kernel would
ignore; wrong closures are found afterwards by their residual (:mod:`rbpf.loops`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from rbpf.poses import wrap


class PoseGraph:
    def __init__(self, poses: np.ndarray):
        self.poses = np.array(poses, dtype=np.float64)
        self._ij = []
        self._z = []
        self._s = []

    def add(self, i: int, j: int, z, sigmas) -> int:
        self._ij.append((int(i), int(j)))
        self._z.append(np.asarray(z, dtype=np.float64))
        self._s.append(np.asarray(sigmas, dtype=np.float64))
        return len(self._ij) - 1

    def remove(self, which) -> None:
        drop = set(int(k) for k in which)
        keep = [k for k in range(len(self._ij)) if k not in drop]
        self._ij = [self._ij[k] for k in keep]
        self._z = [self._z[k] for k in keep]
        self._s = [self._s[k] for k in keep]

    def measurement(self, k: int) -> np.ndarray:
        """z of edge k."""
        return self._z[k]

    def edges(self):
        return (np.array(self._ij, dtype=np.int64).reshape(-1, 2), np.array(self._z).reshape(-1, 3),
                np.array(self._s).reshape(-1, 3))

    def residuals(self, poses=None) -> np.ndarray:
        """(E, 3) whitened residuals of every edge at ``poses`` (the graph's own by default)."""
        p = self.poses if poses is None else poses
        ij, z, s = self.edges()
        return _residuals(p, ij, z) / s

    def optimize(self, iterations: int = 10, tol: float = 1e-6) -> float:
        """Gauss-Newton from the current poses; returns the cost (sum of the squared whitened residuals) at
        the last linearisation."""
        ij, z, s = self.edges()
        if ij.shape[0] == 0:
            return 0.0
        n = self.poses.shape[0]
        p = self.poses
        cost = np.inf
        for _ in range(iterations):
            r = _residuals(p, ij, z) / s
            cost = float((r ** 2).sum())
            H, g = _normal_equations(p, ij, z, s, n)
            dx = spsolve(H, -g).reshape(n, 3)
            p = p + dx
            p[:, 2] = wrap(p[:, 2])
            if np.abs(dx).max() < tol:
                break
        self.poses = p
        return cost


def _residuals(p, ij, z):
    a = p[ij[:, 0]]
    b = p[ij[:, 1]]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    r = np.empty((ij.shape[0], 3))
    r[:, 0] = c * dx + s * dy - z[:, 0]
    r[:, 1] = -s * dx + c * dy - z[:, 1]
    r[:, 2] = wrap(b[:, 2] - a[:, 2] - z[:, 2])
    return r


def _normal_equations(p, ij, z, s, n):
    """H = J^T J and g = J^T r of the whitened residuals, node 0 held by a stiff prior."""
    e = ij.shape[0]
    a = p[ij[:, 0]]
    b = p[ij[:, 1]]
    c, si = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    r = _residuals(p, ij, z) / s
    # Jacobians (E, 3, 3) of the residual with respect to pose i (A) and pose j (B), whitened
    A = np.zeros((e, 3, 3))
    B = np.zeros((e, 3, 3))
    A[:, 0, 0], A[:, 0, 1], A[:, 0, 2] = -c, -si, -si * dx + c * dy
    A[:, 1, 0], A[:, 1, 1], A[:, 1, 2] = si, -c, -c * dx - si * dy
    A[:, 2, 2] = -1.0
    B[:, 0, 0], B[:, 0, 1] = c, si
    B[:, 1, 0], B[:, 1, 1] = -si, c
    B[:, 2, 2] = 1.0
    A /= s[:, :, None]
    B /= s[:, :, None]
    Haa = np.einsum("eki,ekj->eij", A, A)
    Hab = np.einsum("eki,ekj->eij", A, B)
    Hbb = np.einsum("eki,ekj->eij", B, B)
    ga = np.einsum("eki,ek->ei", A, r)
    gb = np.einsum("eki,ek->ei", B, r)
    ii, jj = ij[:, 0], ij[:, 1]
    off = np.arange(3)
    rows, cols, vals = [], [], []

    def block(bi, bj, m):
        rows.append((3 * bi[:, None, None] + off[None, :, None]).repeat(3, axis=2).ravel())
        cols.append((3 * bj[:, None, None] + off[None, None, :]).repeat(3, axis=1).ravel())
        vals.append(m.ravel())

    block(ii, ii, Haa)
    block(jj, jj, Hbb)
    block(ii, jj, Hab)
    block(jj, ii, np.transpose(Hab, (0, 2, 1)))
    rows.append(np.arange(3))
    cols.append(np.arange(3))
    vals.append(np.full(3, 1e8))
    H = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, 3 * n))
    g = np.zeros(3 * n)
    np.add.at(g, (3 * ii[:, None] + off).ravel(), ga.ravel())
    np.add.at(g, (3 * jj[:, None] + off).ravel(), gb.ravel())
    return H, g
