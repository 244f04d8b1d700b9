"""Finding the mode of the scan score: GMapping's step-halving hill climb, annealed coarse to fine."""

import numpy as np
from numba import njit

from scanmatch.score import read_patches, score_pose, scores_patched

ANNEAL = 3.0   # the score's sigma is at least ANNEAL x the current linear step


@njit(cache=True)
def hill_climb(pool, st, table, tox, toy, shift, res, x, y, th, mount, bx, by, fx, fy, kernel, sigma,
               lsigma, null_lik, lstep, astep, iterations, coarse, occ, mean, org):
    """Greedy search over the six moves (+-x, +-y, +-theta; world axes) from (x, y, th): move while a move
    raises the score, else halve the steps, ``iterations`` times.

    While the steps are large the score is smoothed: its sigma is max(sigma, ANNEAL * step), so the first
    rounds see a basin as wide as GMapping's (its flat score) and the last ones the sharp peak. While it is
    smoothed, one beam in ``coarse`` is enough to find the way (the wide score varies slowly from beam to
    beam); the rounds at the sharp peak use every beam. From the first of those rounds on, each beam's cells
    are read once into its patch (``occ``, ``mean``, ``org``: one slot of
    :func:`scanmatch.score.patch_workspace`, with room for every beam; a slot with room for fewer reads the
    map each time) and scored from there, with the same result. Returns (x, y, th, score at sigma,
    evaluations).
    """
    ld = lstep
    ad = astep
    s_eff = max(sigma, ANNEAL * ld)
    # the beams in use: one in ``coarse`` while the score is smoothed, every beam from the sharp rounds on
    if coarse > 1 and s_eff > sigma:
        ubx, uby, ufx, ufy = bx[::coarse].copy(), by[::coarse].copy(), fx[::coarse].copy(), fy[::coarse].copy()
    else:
        ubx, uby, ufx, ufy = bx, by, fx, fy
    cur = score_pose(pool, st, table, tox, toy, shift, res, x, y, th, mount, ubx, uby, ufx, ufy, kernel, s_eff,
                     lsigma, null_lik)[0]
    evals = 1
    refinement = 0
    cx, cy, ct = x, y, th
    can_patch = occ.shape[0] >= bx.shape[0]
    patched = False
    if can_patch and s_eff <= sigma:
        read_patches(pool, st, table, tox, toy, shift, res, cx, cy, ct, mount, bx, by, occ, mean, org)
        patched = True
    back = -1   # after a move, its reverse leads back to the pose just left, which scored lower: skipped
    cand = np.empty((6, 3))
    moves = np.empty(6, dtype=np.int64)
    got = np.empty(6)
    work = np.empty((6, 4))
    while True:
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
        if patched:
            scores_patched(pool, st, table, tox, toy, shift, res, cand, nc, mount, bx, by, fx, fy, kernel, s_eff, occ,
                           mean, org, work, got)
        else:
            for q in range(nc):
                got[q] = score_pose(pool, st, table, tox, toy, shift, res, cand[q, 0], cand[q, 1], cand[q, 2], mount,
                                    ubx, uby, ufx, ufy, kernel, s_eff, lsigma, null_lik)[0]
        evals += nc
        improved = False
        nx, ny, nt = cx, cy, ct
        taken = -1
        for q in range(nc):
            if got[q] > cur:
                cur = got[q]
                nx, ny, nt = cand[q, 0], cand[q, 1], cand[q, 2]
                improved = True
                taken = moves[q]
        if improved:
            cx, cy, ct = nx, ny, nt
            back = taken ^ 1
            continue
        back = -1
        if refinement >= iterations:
            break
        refinement += 1
        ld *= 0.5
        ad *= 0.5
        s_new = max(sigma, ANNEAL * ld)
        if s_new != s_eff:
            s_eff = s_new
            if s_eff <= sigma:
                ubx, uby, ufx, ufy = bx, by, fx, fy
                if can_patch:
                    read_patches(pool, st, table, tox, toy, shift, res, cx, cy, ct, mount, bx, by, occ, mean,
                                 org)
                    patched = True
            if patched:
                cand[0, 0] = cx
                cand[0, 1] = cy
                cand[0, 2] = ct
                scores_patched(pool, st, table, tox, toy, shift, res, cand, 1, mount, bx, by, fx, fy, kernel, s_eff,
                               occ, mean, org, work, got)
                cur = got[0]
            else:
                cur = score_pose(pool, st, table, tox, toy, shift, res, cx, cy, ct, mount, ubx, uby, ufx, ufy, kernel,
                                 s_eff, lsigma, null_lik)[0]
            evals += 1
    if s_eff != sigma:
        cur = score_pose(pool, st, table, tox, toy, shift, res, cx, cy, ct, mount, bx, by, fx, fy, kernel, sigma,
                         lsigma, null_lik)[0]
        evals += 1
    return cx, cy, ct, cur, evals
