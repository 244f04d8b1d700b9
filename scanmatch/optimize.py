"""Finding the mode of the scan score: GMapping's step-halving hill climb."""

from numba import njit

from scanmatch.score import score_pose


@njit(cache=True)
def hill_climb(pool, table, tox, toy, shift, res, x, y, th, mount, bx, by, fx, fy, kernel, occ_thr, sigma,
               lsigma, null_lik, lstep, astep, iterations):
    """Greedy search over the six moves (+-x, +-y, +-theta; world axes) from (x, y, th); the steps halve when
    no move improves, ``iterations`` times. Returns (x, y, th, score, evaluations)."""
    cur = score_pose(pool, table, tox, toy, shift, res, x, y, th, mount, bx, by, fx, fy, kernel, occ_thr,
                     sigma, lsigma, null_lik)[0]
    best = -1.0
    ld = lstep
    ad = astep
    refinement = 0
    evals = 1
    cx, cy, ct = x, y, th
    while True:
        if best >= cur:
            refinement += 1
            ld *= 0.5
            ad *= 0.5
        best = cur
        bx_, by_, bt_ = cx, cy, ct
        for move in range(6):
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
            s = score_pose(pool, table, tox, toy, shift, res, px, py, pt, mount, bx, by, fx, fy, kernel,
                           occ_thr, sigma, lsigma, null_lik)[0]
            evals += 1
            if s > cur:
                cur = s
                bx_, by_, bt_ = px, py, pt
        cx, cy, ct = bx_, by_, bt_
        if not (cur > best or refinement < iterations):
            break
    return cx, cy, ct, best, evals
