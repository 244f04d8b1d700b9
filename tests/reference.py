"""Slow, obviously correct twins of the kernels (plain Python loops), for the tests."""

import math

import numpy as np


STOP_LO = math.log(0.65 / 0.35)   # written out here: the reference does not import the kernel's constants


def ray_cells_ref(u0, v0, u1, v1):
    """Cells whose open square the segment crosses with positive length, ordered along the segment."""
    return [(i, j) for _, _, i, j in _chords(u0, v0, u1, v1, keep_start=True)]


def logodds_update_ref(l_prev, hit, l_occ, l_free, l_0, l_min, l_max):
    """The seeds' binary Bayes filter in log-odds: l_t = l_{t-1} + inverse_model - l_0, clamped."""
    inv = l_occ if hit else l_free
    return min(max(l_prev + inv - l_0, l_min), l_max)


def integrate_ref(cells, pose, mount, ranges, angles, res, model, ray_back=math.inf):
    """Integrate one scan into ``cells`` (a dict (i, j) -> [lo, hits, visits, sx, sy]) beam by beam; the end
    cells of the scan's hits are not cleared by its other beams; with ``model.no_hit_stop`` a no-return ray
    (r >= max_range) changes no log-odds from the first such cell on, or from a cell already occupied
    (p >= 0.65); it still counts its visits. ``ray_back`` finite: the hits alone, each ray from that far
    before its end (from the laser where the ray is shorter)."""
    x, y, t = pose
    lx = x + math.cos(t) * mount[0] - math.sin(t) * mount[1]
    ly = y + math.sin(t) * mount[0] + math.cos(t) * mount[1]
    lt = t + mount[2]
    rays = []
    for r, a in zip(ranges, angles):
        r = float(r)
        if not (r > 0) or math.isinf(r) or math.isnan(r):
            continue
        hit = not (r >= model.max_range or r > model.max_urange)
        length = r if hit else model.max_urange
        ex = lx + length * math.cos(lt + a)
        ey = ly + length * math.sin(lt + a)
        sx, sy = lx, ly
        if not math.isinf(ray_back):
            if not hit:
                continue
            if ray_back < length:
                sx = ex - ray_back * math.cos(lt + a)
                sy = ey - ray_back * math.sin(lt + a)
        rays.append((hit, r >= model.max_range, ex, ey, ray_cells_ref(sx / res, sy / res, ex / res, ey / res)))
    hit_cells = {path[-1] for hit, _, _, _, path in rays if hit}
    for hit, noret, ex, ey, path in rays:
        free = path[:-1] if hit else path
        blocked = False
        for c in free:
            if noret and model.no_hit_stop and (c in hit_cells or cells.get(c, [model.l_0])[0] >= STOP_LO):
                blocked = True
            if c in hit_cells:
                continue
            v = cells.setdefault(c, [model.l_0, 0.0, 0.0, 0.0, 0.0])
            if not blocked:
                v[0] = logodds_update_ref(v[0], False, model.l_occ, model.l_free, model.l_0, model.l_min,
                                          model.l_max)
            v[2] += 1
        if hit:
            c = path[-1]
            v = cells.setdefault(c, [model.l_0, 0.0, 0.0, 0.0, 0.0])
            v[0] = logodds_update_ref(v[0], True, model.l_occ, model.l_free, model.l_0, model.l_min, model.l_max)
            v[1] += 1
            v[2] += 1
            v[3] += ex - c[0] * res
            v[4] += ey - c[1] * res
    return cells


def matches_ref(cells, res, pose, mount, bx, by, fx, fy, kernel, occ_thr):
    """Per beam: (end point x, y, nearest mean hit point x, y, squared distance), or None where no cell in
    the end point's window matches; one beam and one neighbour at a time, from a cell dict."""
    x, y, t = pose
    lx = x + math.cos(t) * mount[0] - math.sin(t) * mount[1]
    ly = y + math.sin(t) * mount[0] + math.cos(t) * mount[1]
    lt = t + mount[2]

    def occ(i, j):
        v = cells.get((i, j))
        if v is None or v[2] <= 0:
            return -1.0
        return v[1] / v[2]

    out = []
    for b in range(len(bx)):
        ex = lx + math.cos(lt) * bx[b] - math.sin(lt) * by[b]
        ey = ly + math.sin(lt) * bx[b] + math.cos(lt) * by[b]
        px = lx + math.cos(lt) * fx[b] - math.sin(lt) * fy[b]
        py = ly + math.sin(lt) * fx[b] + math.cos(lt) * fy[b]
        ie, je = math.floor(ex / res), math.floor(ey / res)
        di, dj = math.floor(px / res) - ie, math.floor(py / res) - je
        best = None
        for xx in range(-kernel, kernel + 1):
            for yy in range(-kernel, kernel + 1):
                i, j = ie + xx, je + yy
                if occ(i, j) > occ_thr and occ(i + di, j + dj) < occ_thr:
                    v = cells[(i, j)]
                    mx, my = i * res + v[3] / v[1], j * res + v[4] / v[1]
                    d2 = (ex - mx) ** 2 + (ey - my) ** 2
                    if best is None or d2 < best[4]:
                        best = (ex, ey, mx, my, d2)
        out.append(best)
    return out


def score_ref(cells, res, pose, mount, bx, by, fx, fy, kernel, occ_thr, sigma, lsigma, null_lik):
    """The lazily evaluated likelihood field, one beam and one neighbour at a time, from a cell dict."""
    s = l = 0.0
    nf = 0
    for m in matches_ref(cells, res, pose, mount, bx, by, fx, fy, kernel, occ_thr):
        if m is not None:
            s += math.exp(-m[4] / (2 * sigma ** 2))
            l += -m[4] / lsigma
            nf += 1
        else:
            l += null_lik / lsigma
    return s, l, nf


def likelihood_grid_ref(points, res, sigma):
    """The correlative matcher's likelihood grid of ``points`` cell by cell: every cell of the points' bounding
    box (with a margin of 3 sigma and one cell) gets round(255 exp(-d^2 / 2 sigma^2)), d the distance in metres
    from its centre to the nearest cell holding a point, found by trying them all. Returns (grid, x0, y0)."""
    pts = np.asarray(points, dtype=np.float64)
    margin = int(math.ceil(3.0 * sigma / res)) + 1
    lo = np.floor(pts.min(axis=0) / res).astype(np.int64) - margin
    hi = np.floor(pts.max(axis=0) / res).astype(np.int64) + margin
    cells = np.unique(np.floor(pts / res).astype(np.int64) - lo, axis=0)      # (j, i) of the points' cells
    w, h = (hi - lo + 1).tolist()
    grid = np.zeros((h, w), dtype=np.uint8)
    for i in range(h):
        for j in range(w):
            d2 = int(np.min((cells[:, 0] - j) ** 2 + (cells[:, 1] - i) ** 2))
            d = math.sqrt(d2) * res
            grid[i, j] = np.uint8(np.round(255.0 * np.exp(-0.5 * (d / sigma) ** 2)))
    return grid, float(lo[0] * res), float(lo[1] * res)


def best_pose_ref(level0, x0, y0, res, pts, guess, cells, steps, da):
    """Exhaustive search of the correlative matcher's window: every translation of ``cells`` cells and every
    angle of ``steps`` steps round ``guess``, scored by the mean of ``level0`` at the points' cells."""
    h, w = level0.shape
    best = (-1.0, 0.0, 0.0, 0.0)
    for a in range(-steps, steps + 1):
        th = guess[2] + a * da
        c, s = math.cos(th), math.sin(th)
        for di in range(-cells, cells + 1):
            for dj in range(-cells, cells + 1):
                x, y = guess[0] + dj * res, guess[1] + di * res
                total = 0
                for px, py in pts:
                    j = math.floor((x + c * px - s * py - x0) / res)
                    i = math.floor((y + s * px + c * py - y0) / res)
                    if 0 <= i < h and 0 <= j < w:
                        total += int(level0[i, j])
                score = total / (255.0 * len(pts))
                if score > best[0]:
                    best = (score, x, y, th)
    return best


def smooth_score_ref(level0, x0, y0, res, pts, pose):
    """Mean of ``level0`` / 255 interpolated bilinearly between cell centres at the points placed at pose."""
    h, w = level0.shape
    c, s = math.cos(pose[2]), math.sin(pose[2])
    total = 0.0
    for px, py in pts:
        u = (pose[0] + c * px - s * py - x0) / res - 0.5
        v = (pose[1] + s * px + c * py - y0) / res - 0.5
        j, i = math.floor(u), math.floor(v)
        for ii, wi in ((i, 1 - (v - i)), (i + 1, v - i)):
            for jj, wj in ((j, 1 - (u - j)), (j + 1, u - j)):
                if 0 <= ii < h and 0 <= jj < w:
                    total += float(level0[ii, jj]) * wi * wj
    return total / (255.0 * len(pts))


def propose_ref(cells, res, prev, moved, mode, score, offsets, gauss, inc, log_density, beams, tuning):
    """One particle's improved proposal, written out: (new pose, log-weight increment, matched).

    ``log_density(p, q)``: the motion model's log density of pose q from pose p (tested on its own);
    ``beams`` = (mount, bx, by, fx, fy); ``tuning`` = (min_score, gate, kernel, sigma, lsigma, occ_thr,
    null_lik). A match is used when its score beats min_score and its mode is within ``gate`` motion sigmas
    (log density above -gate^2 / 2); then every pose of the grid mode + offsets[j] is weighted by the scan's
    likelihood with each beam paired as at the mode, times the motion density; the weighted mean and
    covariance give a Gaussian, sampled with the standard normals ``gauss``; the weight grows by the log of
    the grid's mean weight. Otherwise the motion sample ``moved`` stays, weighted by its likelihood."""
    import numpy as np

    mount, bx, by, fx, fy = beams
    min_score, gate, kernel, sigma, lsigma, occ_thr, null_lik = tuning
    good = score > min_score and (gate <= 0 or log_density(prev, mode) > -0.5 * gate * gate)
    if not good:
        ll = score_ref(cells, res, moved, mount, bx, by, fx, fy, kernel, occ_thr, sigma, lsigma, null_lik)[1]
        return np.array(moved, dtype=float), ll, False
    pairs = matches_ref(cells, res, mode, mount, bx, by, fx, fy, kernel, occ_thr)
    a = []
    for o in offsets:
        q = (mode[0] + o[0], mode[1] + o[1], mode[2] + o[2])
        lx = q[0] + math.cos(q[2]) * mount[0] - math.sin(q[2]) * mount[1]
        ly = q[1] + math.sin(q[2]) * mount[0] + math.cos(q[2]) * mount[1]
        lt = q[2] + mount[2]
        ll = 0.0
        for b, m in enumerate(pairs):
            if m is None:
                ll += null_lik / lsigma
                continue
            ex = lx + math.cos(lt) * bx[b] - math.sin(lt) * by[b]
            ey = ly + math.sin(lt) * bx[b] + math.cos(lt) * by[b]
            ll += -((ex - m[2]) ** 2 + (ey - m[3]) ** 2) / lsigma
        a.append(ll + log_density(prev, q))
    a = np.array(a)
    w = np.exp(a - a.max())
    offs = np.asarray(offsets, dtype=float)
    mu = (w[:, None] * offs).sum(axis=0) / w.sum()
    d = offs - mu
    cov = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(axis=0) / w.sum() + 1e-12 * np.eye(3)
    z = np.linalg.cholesky(cov) @ np.asarray(gauss, dtype=float)
    new = np.array(mode, dtype=float) + mu + z
    new[2] = (new[2] + math.pi) % (2 * math.pi) - math.pi
    return new, a.max() + math.log(w.sum() / len(offsets)), True


def _chords(u0, v0, u1, v1, keep_start=False):
    """(t_in, t_out, i, j) of every cell the segment crosses with positive length (t along it, 0..1), in order;
    ``keep_start``: the start cell even where the segment leaves it at once."""
    out = []
    i0, i1 = sorted((math.floor(u0), math.floor(u1)))
    j0, j1 = sorted((math.floor(v0), math.floor(v1)))
    du, dv = u1 - u0, v1 - v0
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            lo, hi = 0.0, 1.0
            for p, d, a in ((u0, du, i), (v0, dv, j)):
                if d == 0.0:
                    if not (a <= p < a + 1):
                        lo, hi = 1.0, 0.0
                    continue
                ta, tb = (a - p) / d, (a + 1 - p) / d
                lo, hi = max(lo, min(ta, tb)), min(hi, max(ta, tb))
            if hi - lo > 1e-12 or (keep_start and i == math.floor(u0) and j == math.floor(v0)):
                out.append((lo, hi, i, j))
    out.sort()
    return out


def beam_loglik_ref(z, noret, along, model):
    """log p(z | m) of the beam model written out, ``along`` the distances of the occupied cells along the
    beam in order: each returns the beam with probability p_ret (else it passes on), a return from the k-th
    is a Gaussian round its distance; short (exponential, normalised on [0, first]) and random readings; a
    no-return is a dropout or a beam that passed them all."""
    w_hit, w_short, w_max, w_rand, sigma, lam, z_max, p_ret = model
    if noret:
        return math.log(w_max + w_hit * (1.0 - p_ret) ** len(along))
    p = w_rand / z_max
    for k, d in enumerate(along):
        gauss = math.exp(-0.5 * ((z - d) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
        p += w_hit * p_ret * (1.0 - p_ret) ** k * gauss
    if not along or z < along[0]:
        norm = 1.0 if not along else 1.0 - math.exp(-lam * along[0])
        p += w_short * lam * math.exp(-lam * z) / norm
    return math.log(p)


def forward_map_ref(prob, origin, res, beams, band, reach, depth, model, l0, occupied=0.65, max_sweeps=50):
    """Table 9.3 by brute force: the candidate cells (within ``band`` cells of a hit's end cell, or occupied in
    ``prob``) in row-major order, each set to the value with the higher objective, every beam through it
    evaluated from scratch (its first ``depth`` occupied cells found by walking its whole ray: a beam is absorbed
    past them); sweeps until none changes.
    ``beams``: (ox, oy, dx, dy, z, noret). Returns (occupied cells as a set of (j, i), objective, sweeps).""" 
    h, w = len(prob), len(prob[0])
    i0, j0 = round(origin[0] / res), round(origin[1] / res)
    start = {(j, i) for j in range(h) for i in range(w) if prob[j][i] == prob[j][i] and prob[j][i] > occupied}
    cand = set(start)
    for ox, oy, dx, dy, z, noret in beams:
        if noret:
            continue
        ci, cj = math.floor((ox + z * dx) / res) - i0, math.floor((oy + z * dy) / res) - j0
        for jj in range(cj - band, cj + band + 1):
            for ii in range(ci - band, ci + band + 1):
                if 0 <= jj < h and 0 <= ii < w:
                    cand.add((jj, ii))
    rays = []
    for ox, oy, dx, dy, z, noret in beams:
        length = z if noret else z + reach
        ray = []
        for lo, hi, i, j in _chords(ox / res - i0, oy / res - j0, (ox + length * dx) / res - i0,
                                    (oy + length * dy) / res - j0):
            if (j, i) in cand:
                ray.append(((j, i), 0.5 * (lo + hi) * length))
        rays.append(ray)
    occ = {c: c in start for c in cand}
    through = {c: [] for c in cand}
    for b, ray in enumerate(rays):
        for c, _ in ray:
            through[c].append(b)

    def ll(b):
        return beam_loglik_ref(beams[b][4], beams[b][5], [d for c, d in rays[b] if occ[c]][:depth], model)

    sweeps = 0
    for _ in range(max_sweeps):
        sweeps += 1
        changed = 0
        for c in sorted(cand):
            v = occ[c]
            before = sum(ll(b) for b in through[c])
            occ[c] = not v
            after = sum(ll(b) for b in through[c])
            if after - before + (l0 if not v else -l0) > 1e-9:
                changed += 1
            else:
                occ[c] = v
        if changed == 0:
            break
    total = sum(ll(b) for b in range(len(beams))) + l0 * sum(occ.values())
    return {c for c, v in occ.items() if v}, total, sweeps
