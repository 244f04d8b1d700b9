"""Finding the mode of the scan score: GMapping's step-halving hill climb, annealed coarse to fine, and
optionally, once the score is sharp, a fit that moves straight to the mode (:func:`fit_mode`)."""

import math
from collections import namedtuple

import numpy as np
from numba import njit

from scanmatch.score import (Beams, end_cell, laser_frame, nearest, nearest_patched, read_patches, score_pose,
                             scores_patched)

# The hill climb's schedule: first steps (m, rad), step halvings, one beam in ``coarse`` while the score is
# smoothed, and the fit (at most ``fit`` passes, 0: none) after ``fit_from`` halvings (:func:`hill_climb`).
Climb = namedtuple("Climb", ["lstep", "astep", "iterations", "coarse", "fit", "fit_from"])

FIT_TOL_XY = 1e-4    # the fit stops when its step moves the robot less than this (m) ...
FIT_TOL_TH = 1e-4    # ... and turns it less than this (rad)


@njit(cache=True)
def fit_pass(grid, x, y, th, beams, kernel, sigma, patches, patched):
    """One pass over the beams at robot pose (x, y, th): the score (:func:`scanmatch.score.score_pose`'s, to the
    bit; with ``patched``, cells from the patches (``patches``) where they hold them, from the map
    elsewhere) and the rigid motion that best moves the end points onto their nearest mean hit points with the
    score's weights, exp(-d^2 / (2 sigma^2)) (weighted least squares, solved exactly in 2-D).

    Returns (score, matched beams, x', y', th'): the robot moved by that motion."""
    mount, bx, by, fx, fy = beams
    lx, ly, cl, sl = laser_frame(x, y, th, mount)
    inv = 1.0 / grid.res
    m = (1 << grid.shift) - 1
    ks = 0.5 / (sigma * sigma)
    sc = 0.0
    nf = 0
    sw = spx = spy = sqx = sqy = sxx = sxy = syx = syy = 0.0
    for b in range(bx.shape[0]):
        w = end_cell(lx, ly, cl, sl, bx[b], by[b], fx[b], fy[b], inv)
        ex, ey = w[0], w[1]
        if patched:
            best, mx, my = nearest_patched(grid, m, patches, b, w, kernel)
        else:
            best, mx, my = nearest(grid, m, w, kernel)
        if best < math.inf:
            w = math.exp(-best * ks)
            sc += w
            nf += 1
            # the end point u and its hit point v about the laser: the sums keep their precision far from the origin
            ux, uy, vx, vy = ex - lx, ey - ly, mx - lx, my - ly
            sw += w
            spx += w * ux
            spy += w * uy
            sqx += w * vx
            sqy += w * vy
            sxx += w * ux * vx
            sxy += w * ux * vy
            syx += w * uy * vx
            syy += w * uy * vy
    if nf < 3 or sw <= 0.0:
        return sc, nf, x, y, th
    mpx = spx / sw
    mpy = spy / sw
    mqx = sqx / sw
    mqy = sqy / sw
    hxx = sxx / sw - mpx * mqx
    hxy = sxy / sw - mpx * mqy
    hyx = syx / sw - mpy * mqx
    hyy = syy / sw - mpy * mqy
    phi = math.atan2(hxy - hyx, hxx + hyy)
    c = math.cos(phi)
    s = math.sin(phi)
    tx = mqx - (c * mpx - s * mpy)
    ty = mqy - (s * mpx + c * mpy)
    # the motion v -> l + R (v - l) + t (world frame) applied to the robot
    rx = x - lx
    ry = y - ly
    return sc, nf, lx + c * rx - s * ry + tx, ly + s * rx + c * ry + ty, th + phi


@njit(cache=True)
def fit_mode(grid, x, y, th, beams, kernel, sigma, iterations, patches):
    """The mode of the sharp score near (x, y, th) by iterated reweighted fitting: each pass pairs every end
    point with its nearest mean hit point, weights it by its score term and moves the robot by the weighted
    least-squares motion (a minorize-maximize step: with the pairs held, the score cannot drop), while the
    score rises, at most ``iterations`` passes, until the step is below FIT_TOL_XY / FIT_TOL_TH.

    ``patches``: a patch slot with room for every beam, read here at (x, y, th) (patches of one
    cell's reach: the fit starts within a cell of the mode); a slot with room for fewer reads the map.
    Returns (x, y, th, score at sigma, passes)."""
    patched = patches.occ.shape[0] >= beams.bx.shape[0]
    if patched:
        read_patches(grid, x, y, th, beams, patches)
    cur, nf, nx, ny, nt = fit_pass(grid, x, y, th, beams, kernel, sigma, patches, patched)
    passes = 1
    for _ in range(iterations):
        if abs(nt - th) < FIT_TOL_TH and math.hypot(nx - x, ny - y) < FIT_TOL_XY:
            break
        s2, _, mx, my, mt = fit_pass(grid, nx, ny, nt, beams, kernel, sigma, patches, patched)
        passes += 1
        if not s2 > cur:
            break
        x, y, th, cur = nx, ny, nt, s2
        nx, ny, nt = mx, my, mt
    return x, y, th, cur, passes

ANNEAL = 3.0   # the score's sigma is at least ANNEAL x the current linear step


@njit(cache=True, inline="always")
def _candidates(cx, cy, ct, ld, ad, back, cand, moves):
    """The climb's moves from (cx, cy, ct): +-ld in x and y, +-ad in angle (moves 0..5, move m ^ 1 the reverse
    of m), all but ``back``, into ``cand`` (poses) and ``moves`` (their numbers); returns how many."""
    nc = 0
    for move in range(6):
        if move == back:
            continue
        px, py, pt = cx, cy, ct
        if move == 0:
            px += ld
        elif move == 1:
            px -= ld
        elif move == 2:
            py -= ld
        elif move == 3:
            py += ld
        elif move == 4:
            pt += ad
        else:
            pt -= ad
        cand[nc, 0] = px
        cand[nc, 1] = py
        cand[nc, 2] = pt
        moves[nc] = move
        nc += 1
    return nc


@njit(cache=True, inline="always")
def _best(got, nc, cur):
    """The candidate scoring highest above ``cur`` (the first of equals), or
    -1 when none beats it."""
    best = -1
    for q in range(nc):
        if got[q] > cur:
            cur = got[q]
            best = q
    return best


@njit(cache=True)
def hill_climb(grid, x, y, th, beams, kernel, sigma, lsigma, null_lik, climb, patches):
    """Greedy search over the six moves (+-x, +-y, +-theta; world axes) from (x, y, th): move while a move
    raises the score, else halve the steps, ``iterations`` times.

    While the steps are large the score is smoothed: its sigma is max(sigma, ANNEAL * step), so the first
    rounds see a basin as wide as GMapping's (its flat score) and the last ones the sharp peak. While it is
    smoothed, one beam in ``coarse`` is enough to find the way (the wide score varies slowly from beam to
    beam); the rounds at the sharp peak use every beam. From the first of those rounds on, each beam's cells
    are read once into its patch (``patches``: a slot of :func:`scanmatch.score.patch_workspace` with room
    for every beam; one with room for fewer reads the map) and scored from there, with the same result.

    ``climb`` (:data:`Climb`): steps, halvings, beams. With ``fit`` > 0, the rounds after the first ``fit_from``
    halvings are replaced by :func:`fit_mode` (at most ``fit`` passes, at sigma). Returns (x, y, th, score at
    sigma, evaluations), a fit's pass counting as one."""
    ld, ad, iterations, coarse, fit, fit_from = climb
    mount, bx, by, fx, fy = beams
    s_eff = max(sigma, ANNEAL * ld)
    if fit > 0 and fit_from <= 0:
        return fit_mode(grid, x, y, th, beams, kernel, sigma, fit, patches)
    # the beams in use: one in ``coarse`` while the score is smoothed, every beam from the sharp rounds on
    if coarse > 1 and s_eff > sigma:
        used = Beams(mount, bx[::coarse].copy(), by[::coarse].copy(), fx[::coarse].copy(), fy[::coarse].copy())
    else:
        used = beams
    cur = score_pose(grid, x, y, th, used, kernel, s_eff, lsigma, null_lik)[0]
    evals = 1
    refinement = 0
    cx, cy, ct = x, y, th
    can_patch = patches.occ.shape[0] >= bx.shape[0]
    patched = False
    if can_patch and s_eff <= sigma:
        read_patches(grid, cx, cy, ct, beams, patches)
        patched = True
    back = -1   # after a move, its reverse leads back to the pose just left, which scored lower: skipped
    cand = np.empty((6, 3))
    moves = np.empty(6, dtype=np.int64)
    got = np.empty(6)
    work = np.empty((6, 4))
    while True:
        nc = _candidates(cx, cy, ct, ld, ad, back, cand, moves)
        if patched:
            scores_patched(grid, cand, nc, beams, kernel, s_eff, patches, work, got)
        else:
            for q in range(nc):
                got[q] = score_pose(grid, cand[q, 0], cand[q, 1], cand[q, 2], used, kernel, s_eff, lsigma, null_lik)[0]
        evals += nc
        q = _best(got, nc, cur)
        if q >= 0:
            cur = got[q]
            cx, cy, ct = cand[q, 0], cand[q, 1], cand[q, 2]
            back = moves[q] ^ 1
            continue
        back = -1
        if refinement >= iterations:
            break
        refinement += 1
        ld *= 0.5
        ad *= 0.5
        s_new = max(sigma, ANNEAL * ld)
        if fit > 0 and refinement >= fit_from:
            rx, ry, rt, rs, passes = fit_mode(grid, cx, cy, ct, beams, kernel, sigma, fit, patches)
            return rx, ry, rt, rs, evals + passes
        if s_new != s_eff:
            s_eff = s_new
            if s_eff <= sigma:
                used = beams
                if can_patch:
                    read_patches(grid, cx, cy, ct, beams, patches)
                    patched = True
            if patched:
                cand[0, 0], cand[0, 1], cand[0, 2] = cx, cy, ct
                scores_patched(grid, cand, 1, beams, kernel, s_eff, patches, work, got)
                cur = got[0]
            else:
                cur = score_pose(grid, cx, cy, ct, used, kernel, s_eff, lsigma, null_lik)[0]
            evals += 1
    if s_eff != sigma:
        cur = score_pose(grid, cx, cy, ct, beams, kernel, sigma, lsigma, null_lik)[0]
        evals += 1
    return cx, cy, ct, cur, evals
