"""Scan log-likelihood and score at a pose, evaluated lazily at the beam end points.

For each used beam, the end point e is compared with the occupied cells in the (2 kernelSize + 1)^2 window
around its cell: a cell counts when its counting-model occupancy exceeds the grid's ``occ_thr`` and the cell
one diagonal step back along the beam (toward the laser) is not at or above it (so a wall is matched from the
side the beam saw). The cells' states come from the grid's state array ``st``
(:func:`scanmatch.tiles.occupancy_state`, kept by the mapper), so no cell's hits are divided by its visits
here. d is the distance from e to the nearest such cell's mean hit point. Per beam:

    score      += exp(-d^2 / (2 sigma^2))                 (nothing when no cell is found)
    likelihood += -d^2 / lsigma, or null_lik / lsigma      when no cell is found

The likelihood (which weights the particles and shapes the proposal) is GMapping's, parameters and all. The
score (which the hill climb maximises) reads ``sigma`` as a standard deviation in metres: GMapping divides
d^2 by sigma itself, so with its default 0.05 a beam 2 cm off still scores 0.992 and the mode is found only
to within a few centimetres; as a standard deviation the same default gives a peak at the true pose (the
matcher tests recover a known offset to < 2 cm, which the GMapping form does not).

This is the likelihood field (Probabilistic Robotics 6.4) truncated at kernelSize cells and evaluated only
where it is needed, so no field is ever built per update; tests/reference.py scores the same beams cell by
cell, and the tests check the two agree.
"""

import math
from collections import namedtuple

import numpy as np
from numba import njit

from scanmatch.tiles import MX, MY, mean_xy, tile_of

# A scan as the matcher reads it: the laser's pose on the robot (a row per scan where a kernel takes a batch),
# the used beams' end points (bx, by) and their free-check points (fx, fy), in the laser frame
# (:func:`used_beams`).
Beams = namedtuple("Beams", ["mount", "bx", "by", "fx", "fy"])
# One slot of a patch workspace (:func:`patch_workspace`): each beam's cells' states, mean hit offsets, origin.
Patches = namedtuple("Patches", ["occ", "mean", "org"])


@njit(cache=True, inline="always")
def laser_frame(x, y, th, mount):
    """(lx, ly, cos, sin) of the laser's world pose for the robot at (x, y, th): a laser-frame point (u, v) is
    at (lx + cos u - sin v, ly + sin u + cos v)."""
    c = math.cos(th)
    s = math.sin(th)
    lt = th + mount[2]
    return x + c * mount[0] - s * mount[1], y + s * mount[0] + c * mount[1], math.cos(lt), math.sin(lt)


@njit(cache=True, inline="always")
def end_cell(lx, ly, cl, sl, bx, by, fx, fy, inv):
    """A beam's end point (ex, ey) for the laser at (lx, ly) heading (cl, sl) (see :func:`laser_frame`), the
    end point's cell (ie, je), and the step (di, dj) from that cell to the cell of its free-check point (fx,
    fy): (ex, ey, ie, je, di, dj)."""
    ex = lx + cl * bx - sl * by
    ey = ly + sl * bx + cl * by
    px = lx + cl * fx - sl * fy
    py = ly + sl * fx + cl * fy
    ie = int(math.floor(ex * inv))
    je = int(math.floor(ey * inv))
    return ex, ey, ie, je, int(math.floor(px * inv)) - ie, int(math.floor(py * inv)) - je


@njit(cache=True, inline="always")
def _closer(ex, ey, mx, my, best, bmx, bmy):
    """(d^2, mx, my) of the point (mx, my) if it is nearer to (ex, ey) than ``best`` (squared), else as given."""
    d2 = (ex - mx) * (ex - mx) + (ey - my) * (ey - my)
    if d2 < best:
        return d2, mx, my
    return best, bmx, bmy


@njit(cache=True, inline="always")
def _window_in_tile(cells, st, t, a0, c0, w, kernel, res, cx):
    """nearest for a window (and its back cells) inside tile t, its first cell (a0, c0) in the tile: states
    ``st[t, row, column]``, mean hit offsets ``cells[t, row, column, cx]`` and ``cx + 1`` (the pool and MX, or a
    beam's patch, :func:`read_patches`, and 0); ``w`` the end point as :func:`end_cell` gives it."""
    ex, ey, ie, je, di, dj = w
    best = math.inf
    bmx = bmy = 0.0
    for xx in range(2 * kernel + 1):
        a = a0 + xx
        for yy in range(2 * kernel + 1):
            c = c0 + yy
            if st[t, c, a] != 2 or st[t, c + dj, a + di] != 0:
                continue
            mx, my = mean_xy(ie - kernel + xx, je - kernel + yy, cells[t, c, a, cx], cells[t, c, a, cx + 1], res)
            best, bmx, bmy = _closer(ex, ey, mx, my, best, bmx, bmy)
    return best, bmx, bmy


@njit(cache=True, inline="always")
def _in_one_tile(ie, je, di, dj, kernel, shift):
    """Whether the window around cell (ie, je) and its back cells (di, dj) further on lie in one tile."""
    return ((ie - kernel + min(di, 0)) >> shift == (ie + kernel + max(di, 0)) >> shift
            and (je - kernel + min(dj, 0)) >> shift == (je + kernel + max(dj, 0)) >> shift)


@njit(cache=True)
def score_pose(grid, x, y, th, beams, kernel, sigma, lsigma, null_lik):
    """(score, log-likelihood, beams matched) of the scan ``beams`` (:data:`Beams`) at robot pose (x, y, th)
    on the map ``grid`` (:data:`scanmatch.tiles.Grid`)."""
    pool, st, table, tox, toy, shift, res = grid
    mount, bx, by, fx, fy = beams
    lx, ly, cl, sl = laser_frame(x, y, th, mount)
    inv = 1.0 / res
    m = (1 << shift) - 1
    sc = 0.0
    ll = 0.0
    nf = 0
    nohit = null_lik / lsigma
    ks = 0.5 / (sigma * sigma)
    kl = 1.0 / lsigma
    for b in range(bx.shape[0]):
        w = end_cell(lx, ly, cl, sl, bx[b], by[b], fx[b], fy[b], inv)
        ex, ey, ie, je, di, dj = w
        if _in_one_tile(ie, je, di, dj, kernel, shift):
            # most windows: one tile, looked up once (nearest() makes the same test, but calling it here for
            # every beam, inlined or not, made score_pose 1.3-1.4x slower)
            t = tile_of(table, tox, toy, shift, ie, je)
            best = math.inf
            if t >= 0:
                best = _window_in_tile(pool, st, t, (ie - kernel) & m, (je - kernel) & m, w, kernel, res, MX)[0]
        else:
            best = nearest(grid, m, w, kernel)[0]
        if best < math.inf:
            sc += math.exp(-best * ks)
            ll += -best * kl
            nf += 1
        else:
            ll += nohit
    return sc, ll, nf


def used_beams(ranges, angles, max_range, max_urange, lskip, res):
    """End points (bx, by) and free-check points (fx, fy) in the laser frame of the beams used for matching:
    finite readings in (0, maxRange) and not beyond maxUrange, one in lskip + 1."""
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    ok = np.isfinite(r) & (r > 0.0) & (r < max_range) & (r <= max_urange)
    if lskip > 0:
        keep = np.zeros(r.shape[0], dtype=bool)
        keep[lskip::lskip + 1] = True
        ok &= keep
    r = r[ok]
    a = a[ok]
    ca, sa = np.cos(a), np.sin(a)
    back = np.maximum(r - math.sqrt(2.0) * res, 0.0)
    return (np.ascontiguousarray(r * ca), np.ascontiguousarray(r * sa),
            np.ascontiguousarray(back * ca), np.ascontiguousarray(back * sa))


@njit(cache=True)
def loglik_offsets_paired(grid, x, y, th, offsets, beams, kernel, lsigma, null_lik, out):
    """``out[j]`` = the log-likelihood of the scan at pose (x, y, th) + offsets[j], every beam kept paired with
    the mean hit point it is nearest to at (x, y, th) itself (and a beam that finds none there finding none).

    One nearest-cell search per beam, at (x, y, th) only, instead of one per beam and pose: with the pairs held, the sum of squared distances at any pose near (x, y, th) is
    a closed form in a few sums over the beams. For the robot moved by (dx, dy) and turned by a, an end point
    e (q = e - robot) goes to e + d + (R(a) - I) q, so its residual r = e - m (m its mean hit point) becomes
    r + d + (cos a - 1) q + sin a q_perp, with q_perp = (-q_y, q_x), and

        |r'|^2 = |r + d|^2 + (2 - 2 cos a) |q|^2 + 2 (cos a - 1) (r + d) . q + 2 sin a (r + d) . q_perp.

    Within the proposal's grid (a centimetre, a few milliradians) few pairs would change; where one would,
    this is the likelihood of the pairs the mode was found with, which is smooth in the pose."""
    mount, bx, by, fx, fy = beams
    lx, ly, cl, sl = laser_frame(x, y, th, mount)
    inv = 1.0 / grid.res
    m = (1 << grid.shift) - 1
    kl = 1.0 / lsigma
    nf = 0
    nn = 0
    srx = sry = srr = sqq = srq = srp = sqx = sqy = 0.0
    for b in range(bx.shape[0]):
        w = end_cell(lx, ly, cl, sl, bx[b], by[b], fx[b], fy[b], inv)
        ex, ey = w[0], w[1]
        best, mx, my = nearest(grid, m, w, kernel)
        if best < math.inf:
            nf += 1
            rx = ex - mx
            ry = ey - my
            qx = ex - x
            qy = ey - y
            srx += rx
            sry += ry
            srr += rx * rx + ry * ry
            sqq += qx * qx + qy * qy
            srq += rx * qx + ry * qy
            srp += ry * qx - rx * qy
            sqx += qx
            sqy += qy
        else:
            nn += 1
    base = nn * (null_lik / lsigma)
    for j in range(offsets.shape[0]):
        dx = offsets[j, 0]
        dy = offsets[j, 1]
        a = offsets[j, 2]
        h = math.sin(0.5 * a)
        cm1 = -2.0 * h * h          # cos a - 1, without the cancellation
        sa = math.sin(a)
        dq = dx * sqx + dy * sqy    # d . sum q
        dp = dy * sqx - dx * sqy    # d . sum q_perp
        s2 = (srr + 2.0 * (dx * srx + dy * sry) + nf * (dx * dx + dy * dy) - 2.0 * cm1 * sqq
              + 2.0 * cm1 * (srq + dq) + 2.0 * sa * (srp + dp))
        out[j] = base - s2 * kl


@njit(cache=True)
def nearest(grid, m, w, kernel):
    """(d^2, mx, my): the squared distance from end point (ex, ey) in cell (ie, je) to the nearest mean hit
    point (mx, my) of an occupied cell in its window whose cell (di, dj) further on (toward the laser) is not
    at or above occ_thr; (inf, 0, 0) when none. ``w`` = (ex, ey, ie, je, di, dj) (:func:`end_cell`), ``m`` the
    tile side minus one."""
    pool, st, table, tox, toy, shift, res = grid
    ex, ey, ie, je, di, dj = w
    if _in_one_tile(ie, je, di, dj, kernel, shift):
        t = tile_of(table, tox, toy, shift, ie, je)
        if t < 0:
            return math.inf, 0.0, 0.0
        return _window_in_tile(pool, st, t, (ie - kernel) & m, (je - kernel) & m, w, kernel, res, MX)
    best = math.inf
    bmx = bmy = 0.0
    for xx in range(-kernel, kernel + 1):
        for yy in range(-kernel, kernel + 1):
            i = ie + xx
            j = je + yy
            t = tile_of(table, tox, toy, shift, i, j)
            if t < 0 or st[t, j & m, i & m] != 2:
                continue
            i2 = i + di
            j2 = j + dj
            t2 = tile_of(table, tox, toy, shift, i2, j2)
            if t2 >= 0 and st[t2, j2 & m, i2 & m] != 0:
                continue
            mx, my = mean_xy(i, j, pool[t, j & m, i & m, MX], pool[t, j & m, i & m, MY], res)
            best, bmx, bmy = _closer(ex, ey, mx, my, best, bmx, bmy)
    return best, bmx, bmy


# The hill climb's last rounds move each end point by a cell at most (almost every end point stays within a
# cell of where it was when the climb reached its sharp score): the cells around each end point are read
# from the map once (:func:`read_patches`) and those rounds search the patch instead of the map (a patch of
# 2 cells' reach read more cells and was no faster).
PATCH_REACH = 1                       # cells an end point may move and still be scored from its patch
PATCH_SIDE = 2 * (PATCH_REACH + 2) + 1   # + the kernel (1 cell) + the back cell (up to 2 cells further on)


def patch_workspace(slots: int, beams: int):
    """Room for the patches of ``slots`` climbs at once, ``beams`` beams each, laid out as tiles are (row = y):
    occupancy state (0: hits / visits below occ_thr or unobserved, 1: equal, 2: above), the mean hit point's
    offsets (MX, MY), patch origin."""
    return Patches(np.zeros((slots, beams, PATCH_SIDE, PATCH_SIDE), dtype=np.uint8),
                   np.zeros((slots, beams, PATCH_SIDE, PATCH_SIDE, 2), dtype=np.uint8),
                   np.zeros((slots, beams, 2), dtype=np.int64))


@njit(cache=True)
def read_patches(grid, x, y, th, beams, patches):
    """The cells around each beam's end point at pose (x, y, th), PATCH_SIDE a side: their state (``st``; 0
    where never observed) into ``occ[b]``, the mean hit point's offsets (MX, MY) into ``mean[b]``, and
    the patch's first cell into ``org[b]`` (``patches`` = (occ, mean, org))."""
    pool, st, table, tox, toy, shift, res = grid
    mount, bx, by = beams.mount, beams.bx, beams.by
    occ, mean, org = patches
    lx, ly, cl, sl = laser_frame(x, y, th, mount)
    inv = 1.0 / res
    m = (1 << shift) - 1
    half = PATCH_SIDE // 2
    for b in range(bx.shape[0]):
        ex = lx + cl * bx[b] - sl * by[b]
        ey = ly + sl * bx[b] + cl * by[b]
        i0 = int(math.floor(ex * inv)) - half
        j0 = int(math.floor(ey * inv)) - half
        org[b, 0] = i0
        org[b, 1] = j0
        for a in range(PATCH_SIDE):
            i = i0 + a
            for cc in range(PATCH_SIDE):
                j = j0 + cc
                occ[b, cc, a] = 0
                t = tile_of(table, tox, toy, shift, i, j)
                if t < 0:
                    continue
                occ[b, cc, a] = st[t, j & m, i & m]
                if occ[b, cc, a] == 2:
                    mean[b, cc, a, 0] = pool[t, j & m, i & m, MX]
                    mean[b, cc, a, 1] = pool[t, j & m, i & m, MY]


@njit(cache=True, inline="always")
def nearest_patched(grid, m, patches, b, w, kernel):
    """:func:`nearest` for beam b's end point, from its patch (:func:`read_patches`) where the window and its
    back cells lie inside the patch, from the map where they do not: (d^2, mx, my)."""
    occ, mean, org = patches
    ex, ey, ie, je, di, dj = w
    a0 = ie - kernel - org[b, 0]
    c0 = je - kernel - org[b, 1]
    if not (a0 + min(di, 0) >= 0 and a0 + 2 * kernel + max(di, 0) < PATCH_SIDE
            and c0 + min(dj, 0) >= 0 and c0 + 2 * kernel + max(dj, 0) < PATCH_SIDE):
        return nearest(grid, m, w, kernel)
    return _window_in_tile(mean, occ, b, a0, c0, w, kernel, grid.res, 0)


@njit(cache=True)
def scores_patched(grid, poses, n, beams, kernel, sigma, patches, work, out):
    """``out[j]`` = the score of :func:`score_pose` at ``poses[j]``, j < n, with each beam's cells read from its
    patch (:func:`read_patches`) where its window and back cells lie inside it, from the map where they do not.
    The poses are taken beam by beam (a beam's patch is read once for all of them); each pose's sum runs over
    the beams in order with score_pose's arithmetic, so the results are the same to the bit. ``work``: (n, 4)
    scratch."""
    mount, bx, by, fx, fy = beams
    for j in range(n):
        work[j, 0], work[j, 1], work[j, 2], work[j, 3] = laser_frame(poses[j, 0], poses[j, 1], poses[j, 2], mount)
        out[j] = 0.0
    inv = 1.0 / grid.res
    m = (1 << grid.shift) - 1
    ks = 0.5 / (sigma * sigma)
    for b in range(bx.shape[0]):
        for j in range(n):
            lx = work[j, 0]
            ly = work[j, 1]
            cl = work[j, 2]
            sl = work[j, 3]
            w = end_cell(lx, ly, cl, sl, bx[b], by[b], fx[b], fy[b], inv)
            best = nearest_patched(grid, m, patches, b, w, kernel)[0]
            if best < math.inf:
                out[j] += math.exp(-best * ks)


class PatchSlots:
    """Patch workspaces for climbs run in parallel, kept from call to call and grown to the widest scan seen
    (each slot: ``beams`` x PATCH_SIDE^2 cells, 3 bytes a cell)."""

    def __init__(self, slots: int):
        self.slots = max(1, int(slots))
        self.beams = 0
        self._ws = None

    def get(self, beams: int):
        if self._ws is None or beams > self.beams:
            self.beams = max(int(beams), 1)
            self._ws = patch_workspace(self.slots, self.beams)
        return self._ws
