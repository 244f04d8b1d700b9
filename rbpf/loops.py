"""Loop closure for the best particle's path: a pose graph of its updates, closed where the robot returns.

The filter keeps its map consistent only as far as its particles reach back: on a loop of several hundred
metres the true hypothesis may be gone before the loop closes, and the map then shows the place twice. This
back end takes the best path and, walking along it, matches each stretch of scans (the query: the last
``QUERY_PATH`` metres of scans, in the frame of the newest) against local maps of the path's earlier stretches
(``SUBMAP_PATH`` metres of scans round a centre node) that lie within the current pose uncertainty: a window
that grows with the path between the two, closures counting as none (``DRIFT`` of it, at most ``MAX_WINDOW`` m). The
match is a correlative search by branch and bound (:mod:`scanmatch.correlative`), exact on its 5 cm grid. A
match counts when it explains the query well (``MIN_SCORE``) and unambiguously: no pose ``AMBIGUITY_SHIFT`` m
away explains it nearly as well (``AMBIGUITY``), which rejects the slide along a plain corridor, and, for a
match far from the estimate, the estimate itself does not explain it nearly as well either (an alias of a
repeating corridor). It becomes a loop closure only when a second, independent query (one sharing none of
its scans) implies the same correction of the estimate. Each closure is an edge of the pose graph, beside the
edges between consecutive updates that say what the filter measured; the graph is solved
(:mod:`rbpf.posegraph`) after every new closure, so that the search goes on from corrected poses; closures
the graph cannot satisfy beside those it holds are taken out again, and at the end closures whose residual
stays large are dropped. Where the closures moved the path, it is walked again from the corrected poses (at
most ``SWEEPS`` walks in all): a stretch that lay between two closures was only bent into place by the graph,
and the places it passes again now lie within a small window.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from rbpf.posegraph import PoseGraph
from rbpf.poses import compose, inverse, relative
from scanmatch import correlative as cm
from scanmatch.score import used_beams

RES = 0.05              # m, the search's cell
SIGMA = 0.10            # m, the likelihood field's standard deviation
DEPTH = 8               # the branch and bound's coarsest blocks: up to 2^DEPTH cells (12.8 m)
SUBMAP_PATH = 10.0      # m of path on each side of a submap's centre
SUBMAP_STEP = 2.0       # m of path between submap centres
QUERY_PATH = 10.0       # m of path the query's scans span
QUERY_STEP = 2.0        # m of path between queries
MIN_SEPARATION = 30.0   # m of path between a query and a submap it may close with
MIN_WINDOW = 1.0        # m, the search window's half width between poses the graph holds together
DRIFT = 0.15            # the window's growth per metre of path between them (closures count as none)
MAX_WINDOW = 60.0       # m
MIN_ANGLE = 0.10        # rad, the angular window right after a closure
ANGLE_DRIFT = 0.002     # rad per metre
MAX_ANGLE = 0.40        # rad
MAX_REACH = 15.0        # m, points farther from their scan's robot are left out
VOXEL = 0.10            # m, points thinned to one per cell of this size
MIN_SCORE = 0.60        # mean likelihood of the query's points at the match
AGREE_XY = 0.5          # m: two matches confirm each other when the corrections they imply agree this well,
AGREE_THETA = 0.05      # rad
AGREE_XY_FINE = 0.25    # m: a match this close to the estimate ...
AGREE_THETA_FINE = 0.035  # rad: ... confirms it, and the closure holds the estimate: corrections this small
                          # are the refinement's (it climbs every scan against the final map from where the
                          # graph leaves it), and the match's own error would otherwise bend a right estimate
CONFIRM_PATH = 12.0     # m of path within which a match waits for its confirmation
AMBIGUITY = 0.90        # rejected when a pose AMBIGUITY_SHIFT away scores this fraction of the best
AMBIGUITY_SHIFT = 1.0   # m
CANDIDATES = 2          # submaps tried per query, nearest first, one per earlier visit
SEQ_SIGMA = (0.02, 0.02, 0.005)       # consecutive updates: m, m, rad, plus ...
SEQ_PER_M = (0.05, 0.05, 0.01)        # ... this much per metre between them
LOOP_SIGMA = (0.05, 0.05, 0.01)       # a closure's m, m, rad
OUTLIER_CHI = 3.0       # a closure whose whitened residual norm exceeds this after solving is dropped
CACHE = 16              # submaps kept built
RESWEEP = 0.5           # m: the path is walked again when the closures moved a pose by more than this, ...
SWEEPS = 3              # ... at most this many times in all


def robot_points(ranges, angles, mount, max_range, max_urange, reach=MAX_REACH):
    """(P, 2) hit end points in the robot frame, within ``reach`` and thinned to one per VOXEL cell (the beams
    the scan matcher uses, :func:`scanmatch.score.used_beams`)."""
    lx, ly, _, _ = used_beams(ranges, angles, max_range, min(max_urange, reach), 0, RES)
    c, s = math.cos(mount[2]), math.sin(mount[2])
    pts = np.stack([mount[0] + c * lx - s * ly, mount[1] + s * lx + c * ly], axis=1)
    return thin(pts)


def thin(pts):
    if pts.shape[0] == 0:
        return pts
    key = np.floor(pts / VOXEL).astype(np.int64)
    _, first = np.unique(key[:, 0] * 1_000_003 + key[:, 1], return_index=True)
    return pts[np.sort(first)]


def _transform(pose, pts):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([pose[0] + c * pts[:, 0] - s * pts[:, 1], pose[1] + s * pts[:, 0] + c * pts[:, 1]], axis=1)


class LoopCloser:
    """The back end over one path: ``poses`` (N, 3) of its updates, ``points[k]`` the robot-frame points of
    update k."""

    quick = False     # the online closer (rbpf.onlineloops) confirms an estimate without the wide search

    def __init__(self, poses: np.ndarray, points):
        self.points = points
        self.n = poses.shape[0]
        step = np.hypot(*np.diff(poses[:, :2], axis=0).T) if self.n > 1 else np.zeros(0)
        self.dist = np.concatenate([[0.0], np.cumsum(step)])     # path length at each update
        self.graph = PoseGraph(poses)
        self.raw = poses.copy()      # the filter's own poses: a match they explain holds them (_match)
        for k in range(self.n - 1):
            z = relative(poses[k], poses[k + 1])
            d = float(np.hypot(z[0], z[1]))
            sig = [SEQ_SIGMA[i] + SEQ_PER_M[i] * d for i in range(3)]
            self.graph.add(k, k + 1, z, sig)
        self.centres = self._spaced(SUBMAP_STEP)
        self._cache = OrderedDict()
        self.closures = []       # (query node, centre node, edge index, score)
        self.pending = []        # matches waiting for a confirmation: (query, centre, z, score, correction)
        self.tried = 0
        self.rejected = 0        # queries whose closures the graph could not take

    def _spaced(self, step):
        out, nxt = [], 0.0
        for k in range(self.n):
            if self.dist[k] >= nxt:
                out.append(k)
                nxt = self.dist[k] + step
        return np.array(out, dtype=np.int64)

    def _span(self, k, before, after):
        lo = np.searchsorted(self.dist, self.dist[k] - before, side="left")
        hi = np.searchsorted(self.dist, self.dist[k] + after, side="right")
        return range(int(lo), int(hi))

    def _cloud(self, k, nodes):
        """The points of ``nodes`` in node k's frame at the graph's current poses."""
        p = self.graph.poses
        inv_k = inverse(p[k])
        parts = [_transform(compose(inv_k, p[m]), self.points[m]) for m in nodes if self.points[m].shape[0]]
        if not parts:
            return np.zeros((0, 2))
        return thin(np.concatenate(parts))

    def _submap(self, c):
        if c in self._cache:
            self._cache.move_to_end(c)
            return self._cache[c]
        pts = self._cloud(c, self._span(c, SUBMAP_PATH, SUBMAP_PATH))
        pyr = cm.build_pyramid(pts, RES, SIGMA, DEPTH) if pts.shape[0] >= 20 else None
        self._cache[c] = pyr
        if len(self._cache) > CACHE:
            self._cache.popitem(last=False)
        return pyr

    def run(self) -> np.ndarray:
        """Walk the path, close loops, solve; the corrected update poses (N, 3). Where the closures moved the
        path (by more than ``RESWEEP`` m), it is walked once more from the corrected poses: a stretch between
        two closures was only bent into place, and can now be matched within a small window against the
        places it passes again."""
        for sweep in range(SWEEPS):
            start = self.graph.poses.copy()
            if sweep:
                self.pending = []
                self._cache.clear()    # the submaps anew, from the corrected poses
            self._sweep()
            moved = np.hypot(*(self.graph.poses[:, :2] - start[:, :2]).T).max() if self.n else 0.0
            if moved <= RESWEEP:
                break
        self._drop_outliers()
        return self.graph.poses

    def _sweep(self) -> None:
        next_query = QUERY_PATH
        for i in range(self.n):
            if self.dist[i] < next_query:
                continue
            next_query = self.dist[i] + QUERY_STEP
            before = len(self.closures)
            if self._query(i):
                self._solve_or_undo(before)

    def _slack(self, i):
        """Path length (m) between node i and every node, closures counting as none: the pose uncertainty
        between them grows with it."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        n = self.n
        a = np.arange(n - 1)
        rows = [a, a + 1]
        cols = [a + 1, a]
        w = np.diff(self.dist) + 1e-9
        vals = [w, w]
        for q, c, _, _ in self.closures:
            rows += [np.array([q]), np.array([c])]
            cols += [np.array([c]), np.array([q])]
            vals += [np.array([1e-9]), np.array([1e-9])]
        g = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
        return dijkstra(g, indices=i)

    def _query(self, i) -> bool:
        p = self.graph.poses
        far = self.centres[self.dist[self.centres] <= self.dist[i] - MIN_SEPARATION]
        if far.size == 0:
            return False
        slack = self._slack(i)[far] if self.closures else self.dist[i] - self.dist[far]
        half = np.minimum(MAX_WINDOW, MIN_WINDOW + DRIFT * slack)
        half_t = np.minimum(MAX_ANGLE, MIN_ANGLE + ANGLE_DRIFT * slack)
        d = np.hypot(p[far, 0] - p[i, 0], p[far, 1] - p[i, 1])
        ok = d <= half + SUBMAP_PATH
        if not ok.any():
            return False
        # the likeliest first: nearest in units of the window (a far place the graph knows little about
        # before a near one it holds tightly)
        order = np.nonzero(ok)[0][np.argsort(d[ok] / half[ok])]
        # one candidate per visit: centres more than a submap apart along the path
        chosen = []
        for o in order:
            c = far[o]
            if all(abs(self.dist[c] - self.dist[far[q]]) > 2 * SUBMAP_PATH for q in chosen):
                chosen.append(int(o))
            if len(chosen) >= CANDIDATES:
                break
        query = self._cloud(i, self._span(i, QUERY_PATH, 0.0))
        if query.shape[0] < 20:
            return False
        found = False
        closed = {(q, c) for q, c, _, _ in self.closures}
        for o in chosen:
            c = int(far[o])
            if (i, c) in closed:
                continue       # closed on the first walk
            pyr = self._submap(c)
            if pyr is None:
                continue
            self.tried += 1
            m = self._match(i, c, pyr, query, relative(p[c], p[i]), float(half[o]), float(half_t[o]))
            if m is not None:
                found |= self._confirm(i, c, *m)
        return found

    def _match(self, i, c, pyr, query, guess, half, half_t):
        """(z, score): where the query of node i lies in submap c's frame, searched within ``half`` m and
        ``half_t`` rad of ``guess`` (the graph's estimate); None where no match counts. Where the filter's
        own relative pose lies within AGREE_XY_FINE / AGREE_THETA_FINE of the result and explains the query
        about as well (AMBIGUITY of its score), z is the filter's: once closures elsewhere have bent the
        graph, its estimate is no longer the filter's matched path, and holding it would pin the bend in
        place where the scans say the filter was right."""
        m = self._match_graph(i, c, pyr, query, guess, half, half_t)
        if m is None:
            return None
        z, score = m
        base = relative(self.raw[c], self.raw[i])
        d = relative(base, z)
        if math.hypot(d[0], d[1]) <= AGREE_XY_FINE and abs(d[2]) <= AGREE_THETA_FINE:
            at_base = cm.score_at(pyr.levels[0], cm.geometry(pyr), np.ascontiguousarray(query.T), *base)
            if at_base >= AMBIGUITY * score:
                return base, score
        return z, score

    def _match_graph(self, i, c, pyr, query, guess, half, half_t):
        """:meth:`_match` against the graph's estimate ``guess`` alone."""
        if self.quick:
            held = self._holds(pyr, query, guess)
            if held is not None:
                return guess, held
        x, y, t, score = cm.match(pyr, query, guess, half, half_t, MIN_SCORE)
        if score < MIN_SCORE or self._ambiguous(pyr, query, (x, y, t), score):
            return None        # a slide along a plain corridor explains it as well: where, it cannot say
        x, y, t, _ = cm.refine_pose(pyr.levels[0], cm.geometry(pyr), np.ascontiguousarray(query.T),
                                    np.array([x, y, t]), np.array([0.5 * RES, 0.5 * RES / MAX_REACH, 3.0]))
        z = np.array([x, y, t])
        d = relative(guess, z)
        if math.hypot(d[0], d[1]) <= AGREE_XY_FINE and abs(d[2]) <= AGREE_THETA_FINE:
            return guess, score    # the match confirms the estimate: the refinement does the rest
        if math.hypot(x - guess[0], y - guess[1]) > AMBIGUITY_SHIFT and \
                self._local_best(pyr, query, guess) >= AMBIGUITY * score:
            return None        # the estimate explains the query nearly as well: the far match is an alias
        return z, score

    def _confirm(self, i, c, z, score) -> bool:
        """A match becomes a closure only when another, from a query at least QUERY_STEP away, implies the same
        correction of the estimate (the world motion taking pose i to where the match puts it): one place
        that resembles another is seldom followed by a second one that resembles it the same way."""
        p = self.graph.poses
        corr = compose(compose(p[c], z), inverse(p[i]))
        self.pending = [m for m in self.pending if self.dist[i] - self.dist[m[0]] <= CONFIRM_PATH]
        ok = False
        for m in self.pending:
            if self.dist[i] - self.dist[m[0]] < QUERY_PATH:
                continue       # the queries share scans: no independent confirmation
            d = relative(m[4], corr)
            # the two corrections compared where they act: at the query's position
            moved = np.hypot(*(compose(m[4], p[i])[:2] - compose(corr, p[i])[:2]))
            if moved <= AGREE_XY and abs(d[2]) <= AGREE_THETA:
                if not m[5]:
                    self._add_closure(m[0], m[1], m[2], m[3])
                    m[5] = True
                ok = True
        if ok:
            self._add_closure(i, c, z, score)
        self.pending.append([i, c, z, score, corr, ok])
        return ok

    def _add_closure(self, i, c, z, score):
        e = self.graph.add(c, i, z, LOOP_SIGMA)
        self.closures.append((i, c, e, score))

    def _holds(self, pyr, query, guess):
        """The score of the best match within _LOCAL_WINDOW of the estimate ``guess`` where it explains the
        query well (MIN_SCORE) and lies within AGREE_XY_FINE / AGREE_THETA_FINE of it, else None: the wide
        search would only confirm the estimate."""
        pts = np.ascontiguousarray(query.T)
        x, y, t, score = cm.branch_and_bound(pyr.levels, cm.geometry(pyr), pts, np.asarray(guess, dtype=np.float64),
                                             _LOCAL_WINDOW, MIN_SCORE)
        if score < MIN_SCORE:
            return None
        d = relative(guess, np.array([x, y, t]))
        if math.hypot(d[0], d[1]) > AGREE_XY_FINE or abs(d[2]) > AGREE_THETA_FINE:
            return None
        return score

    def _local_best(self, pyr, query, pose) -> float:
        pts = np.ascontiguousarray(query.T)
        return cm.branch_and_bound(pyr.levels, cm.geometry(pyr), pts, np.asarray(pose, dtype=np.float64),
                                   _LOCAL_WINDOW, 0.0)[3]

    def _ambiguous(self, pyr, query, pose, score) -> bool:
        ang = np.linspace(0.0, 2 * math.pi, 16, endpoint=False)
        shifts = np.zeros((16, 3))
        shifts[:, 0] = AMBIGUITY_SHIFT * np.cos(ang)
        shifts[:, 1] = AMBIGUITY_SHIFT * np.sin(ang)
        pts = np.ascontiguousarray(query.T)
        # each shifted pose gets the best of a small search round it, so a slide that lines up again counts
        best = 0.0
        geo = cm.geometry(pyr)
        for sh in shifts:
            g = (pose[0] + sh[0], pose[1] + sh[1], pose[2])
            s = cm.branch_and_bound(pyr.levels, geo, pts, np.array(g), _SMALL_WINDOW, 0.0)[3]
            best = max(best, s)
        return best >= AMBIGUITY * score

    def _solve_or_undo(self, before: int) -> None:
        """Solve with the new closures; where the graph cannot satisfy them beside the closures it holds (a
        closure left more than OUTLIER_CHI of its standard deviations off), they are taken out again."""
        keep = self.graph.poses.copy()
        self.graph.optimize()
        r = self.graph.residuals()
        if all(np.linalg.norm(r[e]) <= OUTLIER_CHI for _, _, e, _ in self.closures):
            return
        self.graph.remove([c[2] for c in self.closures[before:]])
        self.closures = self.closures[:before]
        self.graph.poses = keep
        self.rejected += 1

    def _reindex(self) -> None:
        """Edge indices of the closures after edges were removed: loop edges follow the chain's in order."""
        first = self.n - 1
        self.closures = [(i, c, first + k, s) for k, (i, c, _, s) in enumerate(self.closures)]

    def _drop_outliers(self) -> None:
        while self.closures:
            r = self.graph.residuals()
            bad = [k for k, (_, _, e, _) in enumerate(self.closures) if np.linalg.norm(r[e]) > OUTLIER_CHI]
            if not bad:
                return
            worst = max(bad, key=lambda k: np.linalg.norm(r[self.closures[k][2]]))
            self.graph.remove([self.closures[worst][2]])
            del self.closures[worst]
            self._reindex()
            self.graph.optimize()


_SMALL_WINDOW = np.array([4.0, 4.0, 0.005, 2.0])   # 20 cm and 20 mrad round a shifted pose
_LOCAL_WINDOW = np.array([10.0, 10.0, 0.005, 3.0])  # 50 cm and 50 mrad round the estimate


def close_loops(update_poses, scans, max_range, max_urange):
    """The corrected update poses and a summary; ``scans`` the updates' scans (ranges, angles, laser_pose)."""
    pts = [robot_points(s.ranges, s.angles, s.laser_pose, max_range, max_urange) for s in scans]
    lc = LoopCloser(np.asarray(update_poses, dtype=np.float64), pts)
    poses = lc.run()
    info = {"closures": len(lc.closures), "tried": lc.tried, "rejected": lc.rejected,
            "max_correction_m": float(np.hypot(*(poses[:, :2] - update_poses[:, :2]).T).max())
            if len(poses) else 0.0}
    return poses, info
