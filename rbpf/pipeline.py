"""Runs as lists of steps: read the log, estimate, write the outputs."""

from __future__ import annotations

import os
import time

import numpy as np

from rbpf.config import Config
from rbpf.errors import InputError
from rbpf.pages import CompilerPages
from rbpf.logs import open_log, range_choice
from rbpf.odometry import odometry_stream
from rbpf.poses import compose, inverse, relative_many, wrap


def sample_log_path() -> str:
    """The bundled sample log (made by ``rbpf simulate``)."""
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.join(here, "data", "sample.clf.gz")


def resolve_log(log) -> str:
    return os.fspath(log) if log else sample_log_path()


def effective_config(cfg: Config, log: str, skip_bad_lines: bool = False, notes: list | None = None) -> Config:
    """Fill maxRange / maxUrange from the log where the config leaves them unset; with kiss-icp odometry alone
    and the motion noise left at GMapping's wheel defaults, the narrower kiss-icp noise. ``fused`` keeps the
    wheel noise: where the registration is rejected its increment is the wheels', and where it is accepted it
    can still be off by more than the narrow noise allows (docs/design.md). What the log's ranges gave, and why, is appended to ``notes``."""
    from rbpf.odometry import KISS_MOTION_NOISE, wheel_motion_noise

    if cfg.odometry == "kiss-icp" and all(getattr(cfg, k) == v for k, v in wheel_motion_noise().items()):
        cfg = cfg.replace(**KISS_MOTION_NOISE)
    if cfg.maxRange is not None and cfg.maxUrange is not None:
        return cfg
    mr, mu, why = range_choice(log, skip_bad_lines=skip_bad_lines, **cfg.source_options())
    max_range = cfg.maxRange if cfg.maxRange is not None else mr
    max_urange = cfg.maxUrange if cfg.maxUrange is not None else min(mu, max_range)
    if notes is not None:
        notes.append(why + ("" if cfg.maxRange is None and cfg.maxUrange is None else
                            f" (the configuration sets {'maxRange' if cfg.maxRange is not None else 'maxUrange'})"))
    return cfg.replace(maxRange=float(max_range), maxUrange=float(max_urange))


def measured_lag(cfg: Config, log: str, skip_bad_lines: bool = False):
    """``cfg`` with odomLag filled in from the log's turns where it is unset (wheel odometry, as the filter
    uses it; kiss-icp's own poses need none), and the estimate (None where nothing was measured)."""
    if cfg.odomLag is not None:
        return cfg, None
    if cfg.odometry not in ("wheel", "fused"):
        return cfg.replace(odomLag=0.0), None
    from rbpf import lag

    est = lag.estimate(open_log(log, skip_bad_lines=skip_bad_lines, **cfg.source_options()), cfg.maxRange,
                       cfg.maxUrange)
    return cfg.replace(odomLag=est.seconds), est


def _bar(label, log, cfg, enabled):
    """The progress bar of a job over the whole log, its total counted only when it is shown."""
    import sys

    from rbpf.logs import count_scans
    from rbpf.progress import Progress

    show = sys.stderr.isatty() if enabled is None else bool(enabled)
    return Progress(label, show, total=count_scans(log, **cfg.source_options()) if show else None)


def _has_odometry(log: str, cfg: Config, skip_bad_lines: bool) -> bool:
    """False for a bag with no odometry at all (its first scan cannot be given a pose); CARMEN logs carry
    odometry on every laser line."""
    from rbpf.errors import NoOdometryError
    from rbpf.logs.rosbag import is_bag

    if not is_bag(log):
        return True
    try:
        next(iter(open_log(log, skip_bad_lines=skip_bad_lines, **cfg.source_options())), None)
    except NoOdometryError:
        return False
    return True


def sensor_model(cfg: Config):
    from rbpf.mapper import SensorModel

    return SensorModel(cfg.lOcc, cfg.lFree, cfg.lPrior, cfg.lMin, cfg.lMax, cfg.maxRange, cfg.maxUrange,
                       cfg.noHitStop)


class MapJob:
    """``rbpf map``: the known-pose mapper along raw odometry or a trajectory file."""

    def __init__(self, log, out_dir, cfg: Config, poses: str = "odometry", skip_bad_lines=False,
                 progress: bool | None = None):
        self.log = resolve_log(log)
        self.out_dir = out_dir
        self.poses = poses
        self.skip_bad_lines = skip_bad_lines
        self.progress = progress
        self.cfg = cfg

    def run(self) -> dict:
        from rbpf.outputs import output_dir

        with output_dir(self.out_dir):
            t0 = time.perf_counter()
            self.range_notes = []
            self.cfg = effective_config(self.cfg, self.log, self.skip_bad_lines, self.range_notes)
            grids, stats, n = self._integrate()
            return self._write(grids, stats, n, time.perf_counter() - t0)

    def _trajectory(self):
        if self.poses == "odometry":
            return None
        from rbpf.outputs import read_trajectory

        stamps, poses = read_trajectory(self.poses)
        return dict(zip(stamps, poses))

    def _integrate(self):
        from rbpf.grid import GridSet
        from rbpf.mapper import integrate_scan

        traj = self._trajectory()
        if traj is None and self.cfg.odometry == "none":
            raise InputError(f"{self.log}: odometry = 'none' gives no poses to map with: `rbpf run --odometry none` "
                             "estimates them, and `rbpf map --poses` its trajectory.txt maps them")
        model = sensor_model(self.cfg)
        grids = GridSet(1, self.cfg.delta, self.cfg.tileShift, prior=self.cfg.lPrior)
        reader = odometry_stream(open_log(self.log, skip_bad_lines=self.skip_bad_lines,
                                          **self.cfg.source_options()), self.cfg)
        bar = _bar("map", self.log, self.cfg, self.progress)
        which = np.zeros(1, dtype=np.int64)
        n = 0
        self.stamps, self.odom = [], []
        for k, s in enumerate(reader):
            pose = s.odom if traj is None else traj.get(s.stamp_str)
            if pose is None:
                continue
            if traj is None:
                self.stamps.append(s.stamp_str)
                self.odom.append(s.odom)
            integrate_scan(grids, which, pose[None], s.laser_pose, s.ranges, s.angles, model)
            n += 1
            bar.update(k + 1)
        bar.close()
        if traj is not None and n == 0:
            raise InputError(f"{self.poses}: no timestamp matches a scan of {self.log}")
        return grids, reader.stats, n

    def _write(self, grids, stats, n, wall):
        from rbpf.maps import dense_map, map_quality
        from rbpf.outputs import write_json, write_map, write_text, write_trajectory

        prob, origin = dense_map(grids, 0, self.cfg.mapModel)
        info = write_map(self.out_dir, prob, origin, self.cfg.delta)
        if self.stamps:                 # raw odometry: its trajectory too, for rbpf eval and rbpf compare
            write_trajectory(self.out_dir, self.stamps, np.array(self.odom))
        write_text(os.path.join(self.out_dir, "config.toml"), self.cfg.to_toml())
        metrics = {"log": self.log, "poses": self.poses, "scans_integrated": n, "read": stats.as_dict(),
                   "map": info, "map_quality": map_quality(prob), "wall_s": wall,
                   "tiles": grids.tiles_in_use, "map_bytes": grids.nbytes_in_use(),
                   "ranges": {"maxRange": self.cfg.maxRange, "maxUrange": self.cfg.maxUrange,
                              "why": "; ".join(self.range_notes) or "set by the configuration"}}
        write_json(os.path.join(self.out_dir, "metrics.json"), metrics)
        return metrics


class StopFlag:
    """Set by Ctrl-C or SIGTERM (see :func:`interruptible`); a run checks it after every scan and stops there,
    writing what it computed so far."""

    def __init__(self):
        self.signal_name = None

    def __bool__(self):
        return self.signal_name is not None


def interruptible():
    """A context that yields a :class:`StopFlag` which SIGINT and SIGTERM set, for the duration of a run."""
    import contextlib
    import signal

    @contextlib.contextmanager
    def ctx():
        flag = StopFlag()

        def handler(signum, frame):
            if flag:                       # a second signal: stop now
                raise KeyboardInterrupt
            flag.signal_name = signal.Signals(signum).name

        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            for s in old:
                signal.signal(s, handler)
        except ValueError:  # not the main thread
            old = {}
        try:
            yield flag
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    return ctx()


class ConstantVelocity:
    """The motion input without odometry (``odometry = "none"``): each particle moves at its own recent
    velocity, its motion over its last ``cvSmooth`` updates (the turn over its last ``cvSmoothTurn``) per
    second, for the time since the last scan (at most MAX_GAP s). Every scan is an update, so each particle's
    matching on its own map corrects its prediction scan by scan, and the particles are the hypotheses of where
    the scans slipped (along a corridor, where the matching cannot tell). The scan's odometry pose is the last
    one moved by the best particle's prediction (the run's ``odom`` bookkeeping). The prediction depends only
    on the filter's state and the scans' times, so a resumed run predicts as the interrupted one did."""

    MAX_GAP = 1.0

    def __init__(self, cfg: Config):
        self.smooth = int(cfg.cvSmooth)
        self.smooth_turn = int(cfg.cvSmoothTurn)
        self.pr = cfg.motionModel == "pr"
        self.stamps = np.empty(1024)   # every scan's time, in read order (the path nodes' scan indices index it)
        self.count = 0

    def _add(self, stamp: float) -> None:
        if self.count == self.stamps.shape[0]:
            self.stamps = np.concatenate([self.stamps, np.empty_like(self.stamps)])
        self.stamps[self.count] = stamp
        self.count += 1

    def steps(self, pf) -> np.ndarray:
        """(N, 3) each particle's predicted (forward, left, turn) since its last update."""
        now = self.stamps[self.count - 1]
        step = np.zeros((pf.n, 3))
        for m, axes in ((self.smooth, slice(0, 2)), (self.smooth_turn, slice(2, 3))):
            s0, p0, s1, p1 = pf.recent_paths(m)
            span = self.stamps[s1] - self.stamps[s0]
            dt = np.clip(now - self.stamps[s1], 0.0, self.MAX_GAP)
            scale = np.where((s1 > s0) & (span > 1e-6), dt / np.maximum(span, 1e-6), 0.0)
            step[:, axes] = (relative_many(p0, p1) * scale[:, None])[:, axes]
        return step

    def __call__(self, scan, pf, live: bool = True):
        """(the scan with its predicted odometry pose, each particle's increment in the motion model's form or
        None)."""
        import dataclasses

        self._add(float(scan.stamp))
        if not live:
            return scan, None
        if pf.last_odom is None:
            return dataclasses.replace(scan, odom=np.zeros(3)), None
        step = self.steps(pf)
        odom = compose(pf.last_odom, step[pf.best()])
        return dataclasses.replace(scan, odom=odom), (pr_increments(step) if self.pr else step)


def pr_increments(step):
    """(N, 3) robot-frame steps (forward, left, turn) as the PR model's (rot1, trans, rot2), driving backwards
    as a negative translation (:func:`rbpf.motion.decompose`)."""
    trans = np.hypot(step[:, 0], step[:, 1])
    rot1 = np.where(trans < 1e-9, 0.0, np.arctan2(step[:, 1], step[:, 0]))
    back = np.abs(rot1) > 0.5 * np.pi
    rot1 = np.where(back, wrap(rot1 - np.pi), rot1)
    trans = np.where(back, -trans, trans)
    return np.stack([rot1, trans, wrap(step[:, 2] - rot1)], axis=1)


class OdometryJumps:
    """Cuts odometry jumps out of the stream: a step longer than ``odomJump`` metres between consecutive scans
    is taken as a glitch, not motion. The odometry after it is re-based so that it continues from the pose
    before the jump, the filter re-localises by scan matching, and the jump is reported."""

    def __init__(self, limit: float):
        self.limit = float(limit)
        self.prev_raw = None
        self.fix = np.zeros(3)          # corrected = fix (+) raw
        self.jumps = []

    def __call__(self, scan, k):
        import dataclasses

        raw = np.asarray(scan.odom, dtype=np.float64)
        if self.limit > 0 and self.prev_raw is not None:
            step = float(np.hypot(*(raw[:2] - self.prev_raw[:2])))
            if step > self.limit:
                before = compose(self.fix, self.prev_raw)
                self.fix = compose(before, inverse(raw))
                self.jumps.append({"scan": k, "stamp": scan.stamp_str, "line": scan.line, "metres": step})
        self.prev_raw = raw
        if not self.fix.any():
            return scan
        return dataclasses.replace(scan, odom=compose(self.fix, raw))


def longest_run(values, target) -> tuple:
    """(length, start index) of the longest run of ``target`` in ``values``."""
    best, start, run, s0 = 0, 0, 0, 0
    for i, v in enumerate(values):
        if v == target:
            if run == 0:
                s0 = i
            run += 1
            if run > best:
                best, start = run, s0
        else:
            run = 0
    return best, start


DEPLETION_DEPTH = 10     # distinct ancestors counted this many updates back
DEPLETION_WARN = 50      # warn when they stay at one for this many updates


class Gate:
    """GMapping's update gating: integrate a scan when the odometry has travelled linearUpdate metres or
    turned angularUpdate radians since the last update, or temporalUpdate seconds passed (when > 0)."""

    def __init__(self, cfg: Config):
        self.lin, self.ang, self.per = cfg.linearUpdate, cfg.angularUpdate, cfg.temporalUpdate
        self.prev = None
        self.dist = 0.0
        self.turn = 0.0
        self.t_last = None

    def __call__(self, scan) -> bool:

        if self.prev is None:
            self.prev = scan.odom
            self.t_last = scan.stamp
            return True
        d = scan.odom - self.prev
        self.dist += float(np.hypot(d[0], d[1]))
        self.turn += abs(wrap(float(d[2])))
        self.prev = scan.odom
        if (self.dist >= self.lin or self.turn >= self.ang
                or (self.per > 0 and scan.stamp - self.t_last > self.per)):
            self.dist = self.turn = 0.0
            self.t_last = scan.stamp
            return True
        return False


def compose_trajectory(update_scans, update_poses, odom):
    """A pose for every scan: the pose at the last update composed with the odometry increment since."""

    n = odom.shape[0]
    out = np.empty((n, 3))
    u = np.searchsorted(update_scans, np.arange(n), side="right") - 1
    u = np.maximum(u, 0)
    base = update_poses[u]
    ob = odom[update_scans[u]]
    c, s = np.cos(ob[:, 2]), np.sin(ob[:, 2])
    dx, dy = odom[:, 0] - ob[:, 0], odom[:, 1] - ob[:, 1]
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    dt = odom[:, 2] - ob[:, 2]
    cb, sb = np.cos(base[:, 2]), np.sin(base[:, 2])
    out[:, 0] = base[:, 0] + cb * lx - sb * ly
    out[:, 1] = base[:, 1] + sb * lx + cb * ly
    out[:, 2] = [wrap(v) for v in base[:, 2] + dt]
    return out


SCAN_CACHE_BYTES = 512 << 20   # the beams a run keeps for the steps after the filter (Intel: 10 MB)


class ScanCache:
    """The beams of every scan a run has read, so that the steps after the filter (final map, refinement) need
    not parse the log again: the float32 ranges end to end in chunks of CHUNK values, each distinct angle array
    once, a row of (chunk, start, beams, angle array) and the laser pose a scan (Intel: 10 MB). Past ``budget``
    bytes it gives up (``full``) and those steps read the log. ``items``: the scans kept, a sequence of objects
    with ``ranges``, ``angles`` and ``laser_pose``."""

    CHUNK = 1 << 20

    def __init__(self, budget: int | None = None):
        self.budget = SCAN_CACHE_BYTES if budget is None else budget
        self.nbytes = 0
        self.full = False
        self._clear()

    def _clear(self) -> None:
        self._chunks = []
        self._used = self.CHUNK          # values used in the last chunk (none yet: a new chunk first)
        self._angles = []
        self._rows = np.empty((0, 4), dtype=np.int64)
        self._poses = np.empty((0, 3), dtype=np.float64)
        self._n = 0

    @property
    def items(self):
        return self

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k: int):
        if not 0 <= k < self._n:
            raise IndexError(k)
        c, a, n, g = self._rows[k]
        return _Beams(self._chunks[c][a:a + n], self._angles[g], self._poses[k])

    def __iter__(self):
        for k in range(self._n):
            yield self[k]

    def add(self, scan) -> None:
        if self.full:
            return
        a = scan.angles
        if not self._angles or self._angles[-1].shape != a.shape or not np.array_equal(self._angles[-1], a):
            self._angles.append(np.array(a, dtype=np.float64))
            self.nbytes += self._angles[-1].nbytes
        r = np.asarray(scan.ranges, dtype=np.float32)
        self.nbytes += r.nbytes + 56
        if self.nbytes > self.budget:
            self.full = True
            self._clear()
            return
        if self._used + r.size > self.CHUNK:
            self._chunks.append(np.empty(max(self.CHUNK, r.size), dtype=np.float32))
            self._used = 0
        if self._n == self._rows.shape[0]:
            m = max(1024, 2 * self._n)
            self._rows = np.resize(self._rows, (m, 4))
            self._poses = np.resize(self._poses, (m, 3))
        c = len(self._chunks) - 1
        self._chunks[c][self._used:self._used + r.size] = r
        self._rows[self._n] = (c, self._used, r.size, len(self._angles) - 1)
        self._poses[self._n] = scan.laser_pose
        self._used += r.size
        self._n += 1


class _Beams:
    __slots__ = ("ranges", "angles", "laser_pose")

    def __init__(self, ranges, angles, laser_pose):
        self.ranges = ranges
        self.angles = angles
        self.laser_pose = laser_pose


def _scan_source(scans, cfg, skip_bad_lines):
    """An iterable of scans: ``scans`` itself, or the log it names read anew."""
    if isinstance(scans, (str, os.PathLike)):
        return open_log(scans, skip_bad_lines=skip_bad_lines, **cfg.source_options())
    return scans


def _subset(scans, which, cfg, skip_bad_lines):
    """The scans with the (increasing) indices ``which``."""
    want = set(int(k) for k in which)
    return [s for k, s in enumerate(_scan_source(scans, cfg, skip_bad_lines)) if k in want]


def map_along(scans, cfg, poses, skip_bad_lines=False, log_odds=True):
    """One map with every scan (a log path, read in order, or an iterable of scans) integrated at
    ``poses[k]`` (``log_odds=False``: a map to match against, without log-odds)."""
    from rbpf.grid import GridSet
    from rbpf.mapper import integrate_scan

    grids = GridSet(1, cfg.delta, cfg.tileShift, prior=cfg.lPrior, log_odds=log_odds, occ_thr=cfg.fullnessThreshold)
    model = sensor_model(cfg)
    which = np.zeros(1, dtype=np.int64)
    poses = np.asarray(poses, dtype=np.float64)
    for k, scan in enumerate(_scan_source(scans, cfg, skip_bad_lines)):
        if k >= poses.shape[0]:
            break
        integrate_scan(grids, which, poses[k][None], scan.laser_pose, scan.ranges, scan.angles, model)
    return grids


# refinement climbs: one beam in 4 while the score is smoothed (as accurate as every beam, a fifth faster)
REFINE_COARSE = 4


def refine_trajectory(grids, scans, traj, cfg, model, skip_bad_lines=False, batch: int = 512):
    """Every scan matched against the final map (map 0 of ``grids``) by the hill climb, starting from its
    pose in ``traj``; a scan whose match fails, or moves further than 0.3 m / 0.2 rad, keeps its pose.

    The start is a pose the filter has matched already (to a few centimetres), so the climb starts at half
    the filter's steps with one halving fewer: the same finest step, a third fewer evaluations, and no loss
    of accuracy. It is the whole climb whatever ``fitIterations`` says: these climbs set the trajectory's
    last millimetres, which the fit does not reach (docs/design.md)."""
    import numba

    from rbpf.filter import CLIMB_GROUPS_PER_THREAD
    from rbpf.refine import refine_batch
    from scanmatch.score import PatchSlots, used_beams

    if grids.occ_thr != cfg.fullnessThreshold:
        raise ValueError(f"the map's cells are occupied above {grids.occ_thr}, the matcher's above "
                         f"{cfg.fullnessThreshold}")
    out = traj.copy()
    rows = []
    patches = PatchSlots(CLIMB_GROUPS_PER_THREAD * numba.get_num_threads())
    if cfg.iterations >= 1:
        lstep, astep, iterations = 0.5 * cfg.lstep, 0.5 * cfg.astep, cfg.iterations - 1
    else:
        lstep, astep, iterations = cfg.lstep, cfg.astep, cfg.iterations

    def flush(rows):
        if not rows:
            return
        n = max(r[1][0].size for r in rows)
        S = len(rows)
        B = np.zeros((4, S, max(n, 1)))
        counts = np.zeros(S, dtype=np.int64)
        mounts = np.zeros((S, 3))
        idx = np.array([r[0] for r in rows], dtype=np.int64)
        for q, (k, arrs, mount) in enumerate(rows):
            m = arrs[0].size
            counts[q] = m
            for c in range(4):
                B[c, q, :m] = arrs[c]
            mounts[q] = mount
        new = refine_batch(grids.pool, grids.state, grids.tables[0], grids.tox, grids.toy, grids.tile_shift,
                           grids.resolution, np.ascontiguousarray(out[idx]), mounts, B[0], B[1], B[2], B[3], counts,
                           cfg.kernelSize, cfg.sigma, cfg.lsigma, lstep, astep, iterations, cfg.minimumScore,
                           REFINE_COARSE, *patches.get(max(n, 1)))
        out[idx] = new

    for k, scan in enumerate(_scan_source(scans, cfg, skip_bad_lines)):
        if k >= out.shape[0]:
            break
        rows.append((k, used_beams(scan.ranges, scan.angles, model.max_range, model.max_urange, cfg.lskip,
                                   cfg.delta), np.asarray(scan.laser_pose, dtype=np.float64)))
        if len(rows) >= batch:
            flush(rows)
            rows = []
    flush(rows)
    return out


class RunJob:
    """``rbpf run``: the particle filter over a log; writes the corrected trajectory and map."""

    def __init__(self, log, out_dir, cfg: Config, skip_bad_lines=False, progress: bool | None = None,
                 visualizer=None, stop=None, checkpoint_every: int = 0, resume: bool = False):
        self.stop = stop if stop is not None else StopFlag()
        self.checkpoint_every = int(checkpoint_every)
        self.resume = None
        if resume:
            from rbpf import checkpoint
            from rbpf.config import Config as _C

            meta, data, cfg_toml = checkpoint.load(out_dir)
            import tempfile

            with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
                f.write(cfg_toml)
            try:
                cfg = _C.load(f.name)
            finally:
                os.unlink(f.name)
            log = meta["log"]
            self.resume = (meta, data)
        self.log = resolve_log(log)
        self.out_dir = out_dir
        self.cfg = cfg
        self.skip_bad_lines = skip_bad_lines
        self.progress = progress
        if visualizer is None:
            from rbpf.viz import NullViz

            visualizer = NullViz()
        self.viz = visualizer

    def run(self) -> dict:
        from rbpf.outputs import output_dir

        with output_dir(self.out_dir):
            return self._run()

    def _run(self) -> dict:
        t0 = time.perf_counter()
        self.odometry_note = None
        if self.cfg.odometry == "wheel" and self.resume is None and not _has_odometry(self.log, self.cfg,
                                                                                        self.skip_bad_lines):
            self.cfg = self.cfg.replace(odometry="none")
            self.odometry_note = ("the log has no odometry (no Odometry topic and no /tf to the robot): running "
                                  "with --odometry none")
        self.range_notes = []
        self.cfg = effective_config(self.cfg, self.log, self.skip_bad_lines, self.range_notes)
        t_lag = time.perf_counter()
        self.cfg, self.lag = measured_lag(self.cfg, self.log, self.skip_bad_lines)
        t_lag = time.perf_counter() - t_lag
        try:
            state = self._filter()
            t1 = time.perf_counter()
            metrics = self._write(state)
            metrics["stages_s"]["odometry_lag"] = t_lag
        finally:
            self.viz.close()
        metrics["wall_s"] = time.perf_counter() - t0
        metrics["stages_s"]["outputs"] = time.perf_counter() - t1
        from rbpf.outputs import write_json

        write_json(os.path.join(self.out_dir, "metrics.json"), metrics)
        return metrics

    def _filter(self) -> dict:
        from rbpf.filter import ParticleFilter

        cfg = self.cfg
        rng = np.random.default_rng(cfg.seed)
        model = sensor_model(cfg)
        pf = ParticleFilter(cfg, model, rng)
        start = 0
        history = {"neff": [], "scores": [], "ancestors": []}
        if self.resume is not None:
            from rbpf import checkpoint

            meta, data = self.resume
            checkpoint.restore(pf, meta, data)
            start = meta["next_scan"]
            history = {"neff": list(data["neff"]), "scores": list(data["scores"]),
                       "ancestors": [int(a) for a in data["ancestors"]]}
        gate = Gate(cfg)
        jumps = OdometryJumps(cfg.odomJump)
        predict = ConstantVelocity(cfg) if cfg.odometry == "none" else None
        reader = open_log(self.log, skip_bad_lines=self.skip_bad_lines, **self.cfg.source_options())
        if cfg.odomLag and cfg.odometry in ("wheel", "fused"):
            from rbpf.lag import LaggedOdometry

            reader = LaggedOdometry(reader, cfg.odomLag)   # the wheels' clock set to the laser's
        reader = odometry_stream(reader, cfg)
        bar = _bar("run", self.log, cfg, self.progress)
        stamps, odom = [], []
        cache = ScanCache()
        # LLVM's code pages, read in to load the kernels, dropped once the kernels are loaded (rbpf.pages)
        pages = CompilerPages(not os.environ.get("RBPF_KEEP_LLVM_PAGES"))
        neffs, scores, ancestors = history["neff"], history["scores"], history["ancestors"]
        last_k = start - 1
        t_read = 0.0
        t = time.perf_counter()
        self.interrupted = None
        for k, scan in enumerate(reader):
            t_read += time.perf_counter() - t
            if self.stop:
                break
            increments = None
            if predict is not None:
                scan, increments = predict(scan, pf, live=k >= start)
                due = True
            else:
                scan = jumps(scan, k)
                due = gate(scan)
            if k < start:                       # resuming: replay the deterministic checks, no filtering
                stamps.append(scan.stamp_str)
                odom.append(scan.odom)
                cache.add(scan)
                continue
            last_k = k
            if due:
                info = pf.update(scan, k, increments)
                pages.check()
                ancestors.append(pf.tree.distinct_ancestors(pf.nodes, DEPLETION_DEPTH))
                neffs.append(info["neff"])
                scores.append(float(np.mean(info["score"])))
                info["ancestors"] = ancestors[-1]
                t_viz = time.perf_counter()
                self.viz.update(pf, scan, k, info)
                pf.times["viz"] = pf.times.get("viz", 0.0) + time.perf_counter() - t_viz
                bar.update(k + 1, updates=pf.updates, neff=info["neff"])
                if self.checkpoint_every > 0 and pf.updates % self.checkpoint_every == 0:
                    self._checkpoint(pf, k + 1, history)
            stamps.append(scan.stamp_str)
            odom.append(scan.odom)
            cache.add(scan)
            t = time.perf_counter()
        if self.stop:
            # keep what was computed: the outputs are written for the scans processed so far, and a
            # checkpoint to go on from with --resume
            self.interrupted = self.stop.signal_name
            if pf.updates:
                self._checkpoint(pf, last_k + 1, history)
        bar.update(last_k + 1)
        bar.close()
        pf.times["read"] = t_read
        if hasattr(reader, "seconds"):            # kiss-icp odometry (inside the read time)
            pf.times["odometry"] = reader.seconds
        return {"pf": pf, "stamps": stamps, "odom": np.array(odom), "neff": np.array(neffs),
                "scores": np.array(scores), "stats": reader.stats, "ancestors": ancestors, "jumps": jumps.jumps,
                "scans": self.log if cache.full else cache.items}

    def _checkpoint(self, pf, next_scan, history):
        from rbpf import checkpoint

        t0 = time.perf_counter()
        checkpoint.save(self.out_dir, pf, next_scan, history, self.cfg.to_toml(), self.log)
        pf.times["checkpoints"] = pf.times.get("checkpoints", 0.0) + time.perf_counter() - t0

    def _write(self, st) -> dict:
        from rbpf.grid import GridSet
        from rbpf.mapper import integrate_scan
        from rbpf.maps import dense_map, map_quality
        from rbpf.outputs import crop_to_evidence, write_map, write_text, write_trajectory

        pf, cfg = st["pf"], self.cfg
        if pf.updates == 0:
            raise InputError(f"{self.log}: interrupted before the first scan was processed; nothing to write")
        best = pf.best()
        upd_scans, upd_poses = pf.tree.path(pf.nodes[best])
        traj = compose_trajectory(upd_scans, upd_poses, st["odom"])
        write_trajectory(self.out_dir, st["stamps"], traj)
        loops_info = None
        kept = []

        def upd_scans_read():
            """The updates' scans, read once for the loop closure and the refinement."""
            if not kept:
                kept.append(_subset(st["scans"], upd_scans, cfg, self.skip_bad_lines))
            return kept[0]

        if cfg.loopClosure:
            from rbpf.loops import close_loops

            # the filter's own poses stay in trajectory.online.txt; the rest builds on the closed path
            write_trajectory(self.out_dir, st["stamps"], traj, name="trajectory.online")
            t0 = time.perf_counter()
            upd = upd_scans_read()
            upd_poses, loops_info = close_loops(upd_poses, upd, cfg.maxRange, cfg.maxUrange)
            traj = compose_trajectory(upd_scans, upd_poses, st["odom"])
            write_trajectory(self.out_dir, st["stamps"], traj)
            pf.times["loops"] = time.perf_counter() - t0
        # the particles' maps are done with (the viewer's last frame reads the paths, not the maps): their memory
        # goes back before the final map and the refinement take theirs
        pf.grids.discard()
        # the final map: the best path re-integrated once with the known-pose mapper
        t0 = time.perf_counter()
        grids = GridSet(1, cfg.delta, cfg.tileShift, prior=cfg.lPrior, occ_thr=cfg.fullnessThreshold)
        model = sensor_model(cfg)
        pose_of = dict(zip(upd_scans.tolist(), upd_poses))
        which = np.zeros(1, dtype=np.int64)
        last = int(upd_scans[-1])
        for k, scan in enumerate(_scan_source(st["scans"], cfg, self.skip_bad_lines)):
            if k > last:
                break
            p = pose_of.get(k)
            if p is not None:
                integrate_scan(grids, which, p[None], scan.laser_pose, scan.ranges, scan.angles, model)
        pf.times["final_map"] = time.perf_counter() - t0
        if cfg.refineScans:
            # the filter's own poses (the best path, scans between updates composed with odometry) stay
            # beside the refined ones
            if not cfg.loopClosure:
                write_trajectory(self.out_dir, st["stamps"], traj, name="trajectory.online")
            t1 = time.perf_counter()
            # round 1: the final map's own scans against it, the scans between updates composed from them
            # with odometry; round 2: every scan against the final map's scans at their refined poses.
            # (Round 1 over every scan: 0.0218 m instead of 0.0222 m on Intel, 5 s slower; round 2 against
            # the map of every scan: the same accuracy, 5 s slower.)
            upd = upd_scans_read()
            refined = refine_trajectory(grids, upd, traj[upd_scans], cfg, model, self.skip_bad_lines)
            traj = compose_trajectory(upd_scans, refined, st["odom"])
            again = map_along(upd, cfg, refined, log_odds=False)
            traj = refine_trajectory(again, st["scans"], traj, cfg, model, self.skip_bad_lines)
            write_trajectory(self.out_dir, st["stamps"], traj)
            pf.times["refine"] = time.perf_counter() - t1
        prob, origin = crop_to_evidence(*dense_map(grids, 0, cfg.mapModel), cfg.delta)
        info = write_map(self.out_dir, prob, origin, cfg.delta)
        self.viz.finish(pf, last, float(st["stamps"][last]), prob, origin, cfg.delta)
        write_text(os.path.join(self.out_dir, "config.toml"), cfg.to_toml())
        ne = st["neff"]
        anc = st["ancestors"]
        run, start = longest_run(anc, 1)
        depletion = None
        if run >= DEPLETION_WARN:
            depletion = (f"particle depletion: all particles descended from one ancestor {DEPLETION_DEPTH} updates "
                         f"back for {run} consecutive updates (from update {start}); more particles or a higher "
                         f"ogain keep more hypotheses")
        still = None
        od = st["odom"]
        if cfg.odometry in ("wheel", "fused") and len(od) > 1 and not np.any(np.abs(od - od[0]) > 1e-9):
            still = (f"the log's odometry never moves ({len(od)} scans at one pose), so the filter updated "
                     f"{pf.updates} time(s); for a log without odometry use --odometry none")
        return {
            "odometry_warning": still or getattr(self, "odometry_note", None),
            "ancestors": {"depth": DEPLETION_DEPTH, "mean": float(np.mean(anc)) if anc else 0.0,
                          "min": int(min(anc)) if anc else 0, "updates_with_one": int(sum(a == 1 for a in anc)),
                          "longest_run_of_one": run},
            "depletion_warning": depletion,
            "odometry_jumps": st["jumps"],
            "odometry_lag": dict(self.lag.as_dict(), applied=cfg.odomLag) if getattr(self, "lag", None) else
            {"applied": cfg.odomLag, "why": "set by the configuration" if cfg.odomLag else "not measured"},
            "loop_closure": loops_info,
            "ranges": {"maxRange": cfg.maxRange, "maxUrange": cfg.maxUrange,
                       "why": "; ".join(self.range_notes) or "set by the configuration"},
            "log": self.log, "scans": len(st["stamps"]), "updates": pf.updates, "resamplings": pf.resamplings,
            "particles": pf.n, "best_particle": best,
            "neff": {"mean": float(ne.mean()), "min": float(ne.min()), "last": float(ne[-1])} if ne.size else {},
            "mean_match_score": float(st["scores"].mean()) if st["scores"].size else 0.0,
            "read": st["stats"].as_dict(), "map": info, "map_quality": map_quality(prob),
            "tiles_peak": pf.grids.peak_in_use, "tile_bytes": pf.grids.tile_bytes,
            "maps_mb_peak": pf.grids.peak_in_use * pf.grids.tile_bytes / 2**20, "stages_s": dict(pf.times),
            "interrupted": getattr(self, "interrupted", None),
        }
