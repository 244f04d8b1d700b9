"""Loop closure while the filter runs (``loopClosure = "online"``): the back end of :mod:`rbpf.loops` following
the best particle's path as it grows, and the filter taking its poses when a closure moves them.

On a loop of several hundred metres no particle may hold the true hypothesis when the robot comes back:
each then draws the place a second time beside the first, and the filter's own path stays open however
well the back end closes it at the end. Here the loop closer's pose graph is kept beside the filter: every
``QUERY_STEP`` metres of travel the best particle's path is taken (the part the graph already holds, up to
where the best path has changed since, is kept with its closures; the rest is appended), the new stretch is
matched against the earlier ones exactly as the back end does (windows that grow with the path between,
ambiguity and alias checks, a second independent match to confirm), and closures are solved into the graph.
When the solution moves the newest pose by more than ``APPLY_XY`` / ``APPLY_THETA`` (the filter is off, not
merely a few centimetres from what a match says), every particle takes the corrected path and one map
rebuilt from the updates' scans at the corrected poses: the hypothesis the loop closure proves replaces the
particles' that could not see it. Corrections smaller than that stay in the graph (the final refinement
takes such errors out), so on a log whose loops the particles close themselves the filter runs as without.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from rbpf.loops import (LOOP_SIGMA, QUERY_PATH, QUERY_STEP, RESWEEP, SEQ_PER_M, SEQ_SIGMA, SUBMAP_PATH,
                        SUBMAP_STEP, LoopCloser, robot_points)
from rbpf.posegraph import PoseGraph
from rbpf.poses import compose, relative, wrap

APPLY_XY = 0.20        # m: the particles take the graph's path when a closure moves the newest pose this far ...
APPLY_THETA = 0.03     # rad: ... or turns it this much
# a query made again after the best path's tail changed takes the earlier outcome for the same pair of scans
# where the query's stretch, the estimate and the window are as they were to within these
RECALL_XY, RECALL_THETA = 0.02, 0.005    # m, rad: the stretch's end seen from its start; the estimate
RECALL_WINDOW = 0.25                       # m the window may have grown


class OnlineCloser(LoopCloser):
    """The loop closer's graph over a path that grows and whose newest part may change between calls. A
    candidate whose match within half a metre of the estimate explains the query confirms the estimate
    without the wide search (``quick``): the filter's path is mostly right, and the wide search is for the
    places where it is not."""

    quick = True

    def __init__(self, max_range: float, max_urange: float):
        self.max_range, self.max_urange = float(max_range), float(max_urange)
        self.n = 0
        self.scan_idx = np.zeros(0, dtype=np.int64)
        self.raw = np.zeros((0, 3))              # the filter's poses of the nodes, as last seen
        self.points = []
        self.dist = np.zeros(0)
        self.seq = []                            # (z, sigmas) of the edge k -> k + 1, as the filter measured it
        self.graph = PoseGraph(np.zeros((0, 3)))
        self.centres = np.zeros(0, dtype=np.int64)
        self._cache = OrderedDict()
        self.closures = []
        self.pending = []
        self.queries = []
        self.tried = 0
        self.rejected = 0
        self.applied = 0
        self.recalled = 0
        self.resweeps = 0
        self._memo = {}

    def _match(self, i, c, pyr, query, guess, half, half_t):
        """The loop closer's match, or the outcome of the same query made before (:data:`RECALL_XY`)."""
        lo = self._span(i, QUERY_PATH, 0.0).start
        stretch = relative(self.graph.poses[lo], self.graph.poses[i])
        key = (int(self.scan_idx[i]), int(self.scan_idx[c]), int(self.scan_idx[lo]))
        old = self._memo.get(key)
        if old is not None and _near(old[0], stretch) and _near(old[1], guess) and half <= old[2] + RECALL_WINDOW:
            self.recalled += 1
            return old[3]
        out = super()._match(i, c, pyr, query, guess, half, half_t)
        self._memo[key] = (stretch, guess, half, out)
        return out

    # ---- following the path
    def _common(self, scan_idx, raw) -> int:
        m = min(self.n, scan_idx.shape[0])
        same = (self.scan_idx[:m] == scan_idx[:m]) & np.all(self.raw[:m] == raw[:m], axis=1)
        return m if same.all() else int(np.argmin(same))

    def _truncate(self, m: int) -> None:
        """Keep nodes [0, m): the closures, confirmations, queries and submaps that used later nodes go."""
        if m >= self.n:
            return
        cut = self.dist[m]
        zs = {e: self.graph.measurement(e) for _, _, e, _ in self.closures}
        kept = [(q, c, zs[e], s) for q, c, e, s in self.closures if q < m and c < m]
        self.pending = [p for p in self.pending if p[0] < m and p[1] < m]
        self.queries = [q for q in self.queries if q < m]
        for c in [c for c in self._cache if self.dist[c] + SUBMAP_PATH >= cut]:
            del self._cache[c]
        self.scan_idx, self.raw, self.dist = self.scan_idx[:m], self.raw[:m], self.dist[:m]
        self.points, self.seq = self.points[:m], self.seq[:max(m - 1, 0)]
        self.centres = self.centres[self.centres < m]
        self.n = m
        g = PoseGraph(self.graph.poses[:m])
        for k, (z, s) in enumerate(self.seq):
            g.add(k, k + 1, z, s)
        self.closures = [(q, c, g.add(c, q, z, LOOP_SIGMA), s) for q, c, z, s in kept]
        self.graph = g

    def _append(self, scan_idx, raw, scans) -> None:
        k0 = self.n
        new = np.empty((raw.shape[0], 3))
        prev_raw = self.raw[-1] if k0 else None
        prev = self.graph.poses[-1] if k0 else None
        dist = self.dist[-1] if k0 else 0.0
        dists = np.empty(raw.shape[0])
        for q in range(raw.shape[0]):
            s = scans[int(scan_idx[q])]
            self.points.append(robot_points(s.ranges, s.angles, np.asarray(s.laser_pose, dtype=np.float64),
                                            self.max_range, self.max_urange))
            if prev is None:
                new[q] = raw[q]
            else:
                z = relative(prev_raw, raw[q])
                d = float(np.hypot(z[0], z[1]))
                self.seq.append((z, np.array([SEQ_SIGMA[i] + SEQ_PER_M[i] * d for i in range(3)])))
                new[q] = compose(prev, z)
                new[q, 2] = wrap(new[q, 2])
                dist += d
            dists[q] = dist
            prev_raw, prev = raw[q], new[q]
        self.graph.poses = np.vstack([self.graph.poses, new])
        for k in range(max(k0, 1), k0 + raw.shape[0]):
            self.graph.add(k - 1, k, *self.seq[k - 1])
        self.scan_idx = np.concatenate([self.scan_idx, scan_idx])
        self.raw = np.vstack([self.raw, raw])
        self.dist = np.concatenate([self.dist, dists])
        self.n = k0 + raw.shape[0]
        centres = list(self.centres)
        nxt = self.dist[centres[-1]] + SUBMAP_STEP if centres else 0.0
        for k in range(k0, self.n):
            if self.dist[k] >= nxt:
                centres.append(k)
                nxt = self.dist[k] + SUBMAP_STEP
        self.centres = np.array(centres, dtype=np.int64)

    def step(self, scan_idx, raw, scans):
        """Follow the best path (``scan_idx``, ``raw`` poses; ``scans[k]`` the scan of index k) and query its
        new stretch; the corrected path (N, 3) when the particles should take it, else None."""
        m = self._common(scan_idx, raw)
        self._truncate(m)
        self._append(scan_idx[m:], raw[m:], scans)
        closed = False
        nxt = self.dist[self.queries[-1]] + QUERY_STEP if self.queries else QUERY_PATH
        first = self.queries[-1] + 1 if self.queries else 0
        for i in range(first, self.n):
            if self.dist[i] < nxt:
                continue
            nxt = self.dist[i] + QUERY_STEP
            self.queries.append(i)
            before = len(self.closures)
            if self._query(i):
                self._solve_or_undo(before)
                closed |= len(self.closures) > before
        if not closed or self.n == 0:
            return None
        p, r = self.graph.poses[-1], self.raw[-1]
        if math.hypot(p[0] - r[0], p[1] - r[1]) < APPLY_XY and abs(wrap(p[2] - r[2])) < APPLY_THETA:
            return None
        self.applied += 1
        moved = float(np.hypot(*(self.graph.poses[:, :2] - self.raw[:, :2]).T).max())
        self.raw = self.graph.poses.copy()       # the filter's path is the graph's from now on
        if moved > RESWEEP:
            # as the back end does: the path is walked again from the corrected poses, where the stretches
            # the graph only bent into place can now be matched within small windows (closed pairs stay)
            self.queries, self.pending = [], []
            self._cache.clear()
            self.resweeps += 1
        return self.graph.poses.copy()

    @property
    def nbytes(self) -> int:
        """Bytes of the submaps kept built and of the nodes' points."""
        kept = sum(p.levels.nbytes for p in self._cache.values() if p is not None)
        return kept + sum(p.nbytes for p in self.points)

    def summary(self) -> dict:
        return {"closures": len(self.closures), "tried": self.tried, "recalled": self.recalled,
                "rejected": self.rejected, "applied": self.applied, "resweeps": self.resweeps}


def _near(a, b) -> bool:
    return math.hypot(a[0] - b[0], a[1] - b[1]) <= RECALL_XY and abs(wrap(a[2] - b[2])) <= RECALL_THETA


class FilterLoops:
    """The online closer beside a running filter: checks every QUERY_STEP metres of travel, and
    restarts the particles on the corrected path when the closer says so."""

    def __init__(self, cfg, scans):
        self.cfg = cfg
        self.scans = scans                       # kept scans, indexed by scan index
        self.closer = OnlineCloser(cfg.maxRange, cfg.maxUrange)
        self.travel = 0.0
        self.last = None
        self.seconds = 0.0
        self.checks = 0
        self.summary_kept = None

    def summary(self) -> dict:
        if self.closer is None:
            return self.summary_kept
        return {**self.closer.summary(), "checks": self.checks}

    @property
    def nbytes(self) -> int:
        return 0 if self.closer is None else self.closer.nbytes

    def release(self) -> None:
        """The filter is done: keep the counts of the summary, free the closer's graph, points and submaps."""
        self.summary_kept = self.summary()
        self.closer = None
        self.scans = None

    def after_update(self, pf) -> bool:
        """Called after each update (its scan kept); True when the particles were restarted on a corrected
        path. The travel is the best particle's."""
        import time

        here = pf.poses[pf.best()]
        if self.last is not None:
            self.travel += float(np.hypot(here[0] - self.last[0], here[1] - self.last[1]))
        self.last = here.copy()
        if self.travel < QUERY_STEP:
            return False
        self.travel = 0.0
        t0 = time.perf_counter()
        scan_idx, raw = pf.tree.path(pf.nodes[pf.best()])
        self.checks += 1
        fixed = self.closer.step(scan_idx, raw, self.scans)
        if fixed is not None:
            from rbpf.finalmap import map_along

            pf.drop_maps()        # replaced by the corrected map: their memory back before it is built
            grid = map_along([self.scans[int(k)] for k in scan_idx], self.cfg, fixed, log_odds=False)
            pf.restart(scan_idx, fixed, grid)
        self.seconds += time.perf_counter() - t0
        return fixed is not None
