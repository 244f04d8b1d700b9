"""The Rao-Blackwellized particle filter: the particle set as arrays, one update per gated scan.

One update (Grisetti, Stachniss, Burgard 2007):
1. motion: each particle's pose moved by the odometry increment since the last update, sampled from the
   motion model (:mod:`rbpf.motion`);
2. match: from that sample, the hill climb finds the mode of the scan score on the particle's own map (as
   GMapping's code does; the paper climbs from the prediction without the noise, which lost alignment
   where the odometry is far off: the copies of a particle then all climb from one pose, too few starts);
3. improved proposal: when the mode's score exceeds ``minimumScore``, the poses on a small grid around the
   mode (``llsamplerange/llsamplestep``, ``lasamplerange/lasamplestep``) are weighted by likelihood x motion
   prior (the likelihood with each beam's nearest mean hit point held as found at the mode, unless
   ``proposalRematch``); the Gaussian fitted to them is sampled for the new pose, and the log weight grows by
   the log of their mean (the proposal's normaliser). A failed match (score at or below ``minimumScore``, or, with
   ``matchGate`` > 0, a mode more than that many standard deviations of the motion model from the odometry
   prediction) keeps the motion sample, weighted by its likelihood;
4. resampling: Neff of the weights exp((w - max w) / (ogain 30)), GMapping's smoothing at its 30 particles
   (GMapping divides by ogain N, which flattens the weights N-fold: with hundreds of particles the filter
   then hardly resamples and diverges, docs/design.md); systematic
   resampling when Neff < resampleThreshold N forks maps and paths in O(particles), and resets the weights;
5. map: the scan is integrated into every particle's map at its new pose (copy-on-write tiles; with
   ``particleRays`` finite, only the hits' rays, each over its last ``particleRays`` metres); after a
   resampling, once per parent drawn, its copies sharing the result (the maps of integrating first and
   copying after, without the tiles of the particles not drawn, which lowers the peak).
The best particle is the one with the highest accumulated log weight.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict

import numba
import numpy as np
from numba import njit, prange

from rbpf import motion
from rbpf.grid import GridSet
from rbpf.mapper import SensorModel, integrate_scan
from rbpf.paths import PathTree
from rbpf.resample import neff, normalized, systematic
from scanmatch.optimize import Climb, hill_climb
from scanmatch.score import Beams, Patches, PatchSlots, loglik_offsets_paired, score_pose, used_beams
from scanmatch.tiles import Grid

NULL_LIKELIHOOD = -0.5
CLIMB_GROUPS_PER_THREAD = 1   # particles' climbs run in this many interleaved groups per thread (prange hands
                              # each thread an equal run of groups: with 1, 15 + 15 particles of 30; with 4, 16 + 14)
TEMPER_PARTICLES = 30   # weights are tempered by 1 / (ogain * this), whatever the number of particles


@njit(cache=True, parallel=True)
def _match(maps, moved, beams, kernel, sigma, lsigma, climb, patches):
    """Each particle's hill climb on its own map (``maps``: a :data:`Grid` whose table is a stack of the
    particles' tables); the particles in ``patches.occ.shape[0]`` interleaved groups run in parallel, each group
    with its own patch slot."""
    pool, st, tables, tox, toy, shift, res = maps
    occ, mean, org = patches
    n = moved.shape[0]
    mode = np.empty_like(moved)
    score = np.empty(n)
    evals = np.empty(n, dtype=np.int64)
    slots = occ.shape[0]
    for c in prange(slots):
        for k in range(c, n, slots):
            x, y, t, s, e = hill_climb(Grid(pool, st, tables[k], tox, toy, shift, res), moved[k, 0], moved[k, 1],
                                       moved[k, 2], beams, kernel, sigma, lsigma, NULL_LIKELIHOOD, climb,
                                       Patches(occ[c], mean[c], org[c]))
            mode[k, 0] = x
            mode[k, 1] = y
            mode[k, 2] = motion.wrap(t)
            score[k] = s
            evals[k] = e
    return mode, score, evals


@njit(cache=True, parallel=True)
def _propose(maps, prev, moved, mode, score, offsets, gauss, inc, noise, beams, tuning):
    """The improved proposal for every particle; ``inc`` (N, 3) is each particle's odometry increment in the
    form of the motion model of ``noise`` (:func:`rbpf.motion.noise`). Each beam keeps the nearest mean hit
    point found at the mode (:func:`scanmatch.score.loglik_offsets_paired`: one search per beam instead of one
    per beam and pose). ``tuning``: (minimumScore, matchGate, kernelSize, sigma, lsigma)."""
    pool, st, tables, tox, toy, shift, res = maps
    min_score, gate, kernel, sigma, lsigma = tuning
    n = prev.shape[0]
    nk = offsets.shape[0]
    new = np.empty_like(prev)
    dlogw = np.empty(n)
    ok = np.zeros(n, dtype=np.bool_)
    for k in prange(n):
        grid = Grid(pool, st, tables[k], tox, toy, shift, res)
        ik = (inc[k, 0], inc[k, 1], inc[k, 2])
        good = score[k] > min_score
        if good and gate > 0.0:
            # optional: a mode the motion model rules out (beyond ``gate`` sigmas of the odometry prediction)
            # counts as a failed match
            lpm = motion.log_density(prev[k, 0], prev[k, 1], prev[k, 2], mode[k, 0], mode[k, 1], mode[k, 2], ik,
                                     noise)
            good = lpm > -0.5 * gate * gate
        if good:
            a = np.empty(nk)
            # the scan's log-likelihood at every pose of the grid (one pass over the beams)
            loglik_offsets_paired(grid, mode[k, 0], mode[k, 1], mode[k, 2], offsets, beams, kernel, lsigma,
                                  NULL_LIKELIHOOD, a)
            for j in range(nk):
                qx = mode[k, 0] + offsets[j, 0]
                qy = mode[k, 1] + offsets[j, 1]
                qt = mode[k, 2] + offsets[j, 2]
                lp = motion.log_density(prev[k, 0], prev[k, 1], prev[k, 2], qx, qy, qt, ik, noise)
                a[j] += lp
            amax = a.max()
            w = np.exp(a - amax)
            sw = w.sum()
            mu = np.zeros(3)
            for j in range(nk):
                for d in range(3):
                    mu[d] += w[j] * offsets[j, d]
            mu /= sw
            c = np.zeros((3, 3))
            for j in range(nk):
                for d in range(3):
                    for e in range(3):
                        c[d, e] += w[j] * (offsets[j, d] - mu[d]) * (offsets[j, e] - mu[e])
            c /= sw
            for d in range(3):
                c[d, d] += 1e-12
            # Cholesky of the 3 x 3 covariance
            l00 = math.sqrt(max(c[0, 0], 1e-18))
            l10 = c[1, 0] / l00
            l20 = c[2, 0] / l00
            l11 = math.sqrt(max(c[1, 1] - l10 * l10, 1e-18))
            l21 = (c[2, 1] - l20 * l10) / l11
            l22 = math.sqrt(max(c[2, 2] - l20 * l20 - l21 * l21, 1e-18))
            z0, z1, z2 = gauss[k, 0], gauss[k, 1], gauss[k, 2]
            new[k, 0] = mode[k, 0] + mu[0] + l00 * z0
            new[k, 1] = mode[k, 1] + mu[1] + l10 * z0 + l11 * z1
            new[k, 2] = motion.wrap(mode[k, 2] + mu[2] + l20 * z0 + l21 * z1 + l22 * z2)
            dlogw[k] = amax + math.log(sw / nk)
            ok[k] = True
        else:
            new[k, 0] = moved[k, 0]
            new[k, 1] = moved[k, 1]
            new[k, 2] = moved[k, 2]
            dlogw[k] = score_pose(grid, moved[k, 0], moved[k, 1], moved[k, 2], beams, kernel, sigma, lsigma,
                                  NULL_LIKELIHOOD)[1]
    return new, dlogw, ok


def proposal_offsets(cfg) -> np.ndarray:
    """The grid of (dx, dy, dtheta) offsets around the mode where the proposal is evaluated."""
    def axis(rng_, step):
        n = int(math.floor(rng_ / step + 1e-9))
        return np.arange(-n, n + 1) * step
    lx = axis(cfg.llsamplerange, cfg.llsamplestep)
    la = axis(cfg.lasamplerange, cfg.lasamplestep)
    g = np.stack(np.meshgrid(lx, lx, la, indexing="ij"), axis=-1).reshape(-1, 3)
    return np.ascontiguousarray(g)


class ParticleFilter:
    """N particles: poses, log weights, accumulated log weights, path nodes, copy-on-write maps."""

    def __init__(self, cfg, model: SensorModel, rng: np.random.Generator, fixed_map: GridSet | None = None,
                 start_map: GridSet | None = None):
        """``fixed_map``: a GridSet of one map that every particle matches against and none changes
        (localization on a saved map, rbpf.localize); ``start_map``: one map every particle starts from and
        goes on building (mapping that continues an earlier run, rbpf.continuation); without either each
        particle builds its own from nothing."""
        self.cfg = cfg
        self.model = model
        self.rng = rng
        n = cfg.particles
        self.mapping = fixed_map is None
        given = fixed_map if fixed_map is not None else start_map
        if fixed_map is not None and start_map is not None:
            raise ValueError("a fixed map or a map to start from, not both")
        if given is None:
            # the particles' maps keep no log-odds: the filter reads only the counting model, the mean hit
            # points and the cell states (5 bytes a cell instead of 9); the final map is re-integrated
            self.grids = GridSet(n, cfg.delta, cfg.tileShift, prior=cfg.lPrior, log_odds=False,
                                 occ_thr=cfg.fullnessThreshold)
        else:
            if given.n_maps != 1:
                raise ValueError("the map given to the particles is one map")
            self.grids = given
            given.fork(np.zeros(n, dtype=np.int64))      # every particle reads the one map's tiles
        self.poses = np.zeros((n, 3))
        self.logw = np.zeros(n)
        self.acc = np.zeros(n)
        self.tree = PathTree()
        self.nodes = np.full(n, -1, dtype=np.int64)
        self._prune_at = 64 * n
        self.offsets = proposal_offsets(cfg)
        # the motion noise's floors (translation m, rotation rad): without odometry the increment is a
        # constant-velocity prediction, wrong by about cvSigmaXY / cvSigmaTheta per update however slow
        self.floors = ((float(cfg.cvSigmaXY), float(cfg.cvSigmaTheta)) if cfg.odometry == "none"
                       else (motion.SIGMA_FLOOR, motion.SIGMA_FLOOR))
        self.last_odom = None
        self.updates = 0
        self.resamplings = 0
        self.tiles_peak_before = 0      # the most tiles in use by the maps that restart() replaced
        self.times = defaultdict(float)
        self._all = np.arange(n, dtype=np.int64)
        self._patches = PatchSlots(min(n, CLIMB_GROUPS_PER_THREAD * numba.get_num_threads()))

    @property
    def n(self) -> int:
        return self.poses.shape[0]

    def resize(self, n: int, cfg=None) -> None:
        """``n`` particles drawn from the present ones by their weights (systematic resampling), weights
        reset; ``cfg`` (its ``particles`` = n), the configuration from then on. Global localization starts
        with many particles and goes on with few once they agree."""
        w = normalized(self.logw, 1.0 / (self.cfg.ogain * TEMPER_PARTICLES))
        self._take(systematic(w, self.rng, n))
        if cfg is not None:
            self.cfg = cfg

    def _take(self, idx: np.ndarray) -> None:
        """The particles become copies of particles ``idx`` (maps and paths forked in O(particles)), their
        weights even."""
        self.grids.fork(idx)
        self.poses = self.poses[idx]
        self.nodes = self.nodes[idx]
        self.acc = self.acc[idx]
        self.logw = np.zeros(idx.shape[0])
        if idx.shape[0] != self._all.shape[0]:
            self._all = np.arange(idx.shape[0], dtype=np.int64)

    def drop_maps(self) -> None:
        """The particles' maps dropped, their memory handed back (a :meth:`restart` replaces them)."""
        self.tiles_peak_before = max(self.tiles_peak_before, self.grids.peak_in_use)
        self.grids.discard()

    def restart(self, scans: np.ndarray, poses: np.ndarray, grid: GridSet) -> None:
        """Every particle on one path (update scan indices ``scans``, ``poses``) and one map ``grid`` (a
        GridSet of one map, shared copy-on-write), at the path's last pose, weights even: the online loop
        closure's corrected hypothesis replacing the particles' (rbpf.onlineloops)."""
        self.drop_maps()
        grid.fork(np.zeros(self.n, dtype=np.int64))
        self.grids = grid
        tree = PathTree()
        node = np.full(1, -1, dtype=np.int64)
        for k in range(scans.shape[0]):
            node = tree.extend(node, poses[k][None], int(scans[k]))
        self.tree = tree
        self.nodes = np.full(self.n, node[0], dtype=np.int64)
        self.poses = np.tile(poses[-1], (self.n, 1))
        self.logw = np.zeros(self.n)
        self.acc = np.zeros(self.n)
        self._prune_at = 64 * self.n

    def best(self) -> int:
        return int(np.argmax(self.acc))

    def recent_paths(self, m: int):
        """(scan indices, poses) of every particle's path m updates back (the root where a path is shorter),
        and (scan indices, poses) now: four arrays, (N,), (N, 3), (N,), (N, 3)."""
        tree = self.tree
        node = self.nodes
        q = node.copy()
        for _ in range(m):
            up = tree.parent[q]
            q = np.where(up >= 0, up, q)
        return tree.scan[q], tree.pose[q], tree.scan[node], tree.pose[node]

    def update(self, scan, scan_index: int, increments=None) -> dict:
        """One update with ``scan``; the particles move by the odometry increment since the last update, or by
        ``increments`` (N, 3), one of each particle's own in the form of the motion model (odometry "none")."""
        cfg, tm = self.cfg, self.times
        mount = np.ascontiguousarray(scan.laser_pose, dtype=np.float64)
        if self.last_odom is None:
            self.poses[:] = scan.odom
            info = {"score": np.zeros(self.n), "matched": np.zeros(self.n, dtype=bool)}
        else:
            t0 = time.perf_counter()
            mm = motion.MODELS[cfg.motionModel]
            inc = (np.tile(np.asarray(motion.increment(self.last_odom, scan.odom, mm), dtype=np.float64), (self.n, 1))
                   if increments is None else np.ascontiguousarray(increments, dtype=np.float64))
            noise = self.rng.standard_normal((self.n, 3))
            gauss = self.rng.standard_normal((self.n, 3))
            moved = motion.sample_each(self.poses, inc, noise, cfg.srr, cfg.srt, cfg.str, cfg.stt, mm, *self.floors)
            t1 = time.perf_counter()
            tm["motion"] += t1 - t0
            beams = Beams(mount, *used_beams(scan.ranges, scan.angles, self.model.max_range,
                                             self.model.max_urange, cfg.lskip, cfg.delta))
            maps = self.grids.view()
            climb = Climb(float(cfg.lstep), float(cfg.astep), int(cfg.iterations), int(cfg.coarseSkip + 1),
                          int(cfg.fitIterations), int(cfg.fitFrom))
            mode, score, _ = _match(maps, moved, beams, cfg.kernelSize, cfg.sigma, cfg.lsigma, climb,
                                    self._patches.get(beams.bx.shape[0]))
            t2 = time.perf_counter()
            tm["matching"] += t2 - t1
            # the gate checks a match against the odometry; without odometry the prediction is the filter's
            # own extrapolation, and a match far from it says the robot changed its speed, not that it is wrong
            gate = 0.0 if cfg.odometry == "none" else cfg.matchGate
            tuning = (float(cfg.minimumScore), float(gate), int(cfg.kernelSize), float(cfg.sigma), float(cfg.lsigma))
            new, dlogw, ok = _propose(maps, self.poses, moved, mode, score, self.offsets, gauss, inc,
                                      motion.noise(cfg.srr, cfg.srt, cfg.str, cfg.stt, mm, *self.floors), beams, tuning)
            t3 = time.perf_counter()
            tm["proposal"] += t3 - t2
            self.poses = new
            self.logw += dlogw
            self.acc += dlogw
            tm["weights"] += time.perf_counter() - t3
            info = {"score": score, "matched": ok}
        self.nodes = self.tree.extend(self.nodes, self.poses, scan_index)
        w = normalized(self.logw, 1.0 / (cfg.ogain * TEMPER_PARTICLES))
        ne = neff(w)
        resampled = self.last_odom is not None and ne < cfg.resampleThreshold * self.n
        t4 = time.perf_counter()
        which = self._all
        if resampled:
            # resampling first, as GMapping does: the scan is integrated once per parent drawn (its copies have
            # one pose and one map, so the same result), into its first copy, which the others then share;
            # the same maps as integrating every particle before the copies are made, without the tiles and
            # time of the particles not drawn
            idx = systematic(w, self.rng)
            self._take(idx)
            self.resamplings += 1
            _, which, inv = np.unique(idx, return_index=True, return_inverse=True)
            tm["resampling"] += time.perf_counter() - t4
            t4 = time.perf_counter()
        if self.mapping:
            integrate_scan(self.grids, which, self.poses[which], mount, scan.ranges, scan.angles, self.model,
                           cfg.particleRays)
            if resampled:   # the copies of each parent take the map its first copy has just updated
                self.grids.adopt(which[inv])
        t5 = time.perf_counter()
        tm["mapping"] += t5 - t4
        if self.tree.size > self._prune_at:
            self.nodes = self.tree.prune(self.nodes)
            # the live paths alone outgrow any fixed bound (a long log's common trunk): prune again when the
            # tree has doubled, so pruning costs O(1) per node however long the log
            self._prune_at = max(64 * self.n, 2 * self.tree.size)
        tm["resampling"] += time.perf_counter() - t5
        self.last_odom = np.array(scan.odom, dtype=np.float64)
        self.updates += 1
        info.update(neff=ne, resampled=resampled, weights=w)
        return info
