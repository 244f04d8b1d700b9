"""``rbpf run``: read the log, filter, close the loops, build the final map, refine, write the outputs."""

from __future__ import annotations

import os
import time

import numpy as np

from rbpf.config import Config
from rbpf.errors import InputError
from rbpf.memory import MemoryLog
from rbpf.finalmap import compose_trajectory, final_map, map_along, refine_trajectory
from rbpf.pages import CompilerPages
from rbpf.prediction import ConstantVelocity, Gate, OdometryJumps
from rbpf.prepare import (effective_config, has_odometry, measured_lag, motion_stream, progress_bar, resolve_log,
                           sensor_model)
from rbpf.report import DEPLETION_DEPTH, run_metrics
from rbpf.scanstore import ScanCache, subset
from rbpf.stopping import StopFlag


def _resume_state(out_dir):
    """(the checkpoint's metadata and arrays, its configuration) saved in ``out_dir``."""
    import tempfile

    from rbpf import checkpoint

    meta, data, cfg_toml = checkpoint.load(out_dir)
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
        f.write(cfg_toml)
    try:
        cfg = Config.load(f.name)
    finally:
        os.unlink(f.name)
    return (meta, data), cfg


class RunJob:
    """``rbpf run``: the particle filter over a log; writes the corrected trajectory and map."""

    def __init__(self, log, out_dir, cfg: Config, skip_bad_lines=False, progress: bool | None = None,
                 visualizer=None, stop=None, checkpoint_every: int = 0, resume: bool = False,
                 release_compiler_pages: bool = False, continue_from=None, initial_pose=None):
        """``continue_from``: the output folder of an earlier run whose map this run extends
        (rbpf.continuation), the new log's first pose ``initial_pose`` (x, y, theta in that map's frame) or,
        without it, found by global localization on that map."""
        if continue_from is not None and resume:
            raise InputError("--resume goes on with the same log; --continue extends an earlier run's map "
                             "with a new log: one or the other")
        if initial_pose is not None and continue_from is None:
            raise InputError("--initialPose places the log on an earlier run's map: give it with --continue DIR")
        self.continue_from = continue_from
        self.initial_pose = None if initial_pose is None else np.asarray(initial_pose, dtype=np.float64)
        self.previous = None
        self.start_info = None
        self.stop = stop if stop is not None else StopFlag()
        self.checkpoint_every = int(checkpoint_every)
        self.release_compiler_pages = bool(release_compiler_pages)
        self.resume = None
        if resume:
            self.resume, cfg = _resume_state(out_dir)
            log = self.resume[0]["log"]
        self.log = resolve_log(log)
        self.out_dir = out_dir
        self.cfg = cfg
        self.skip_bad_lines = skip_bad_lines
        self.progress = progress
        if visualizer is None:
            from rbpf.viz import NullViz

            visualizer = NullViz()
        self.viz = visualizer
        self.odometry_note = None
        self.range_notes = []
        self.lag = None
        self.interrupted = None
        self.online = None
        self.online_note = None
        self.refinement = None     # what the refinement's two rounds did with their scans
        self.memory = MemoryLog()

    def run(self) -> dict:
        from rbpf.outputs import output_dir

        with output_dir(self.out_dir):
            return self._run()

    def _run(self) -> dict:
        t0 = time.perf_counter()
        if self.cfg.odometry == "wheel" and self.resume is None and not has_odometry(self.log, self.cfg,
                                                                                       self.skip_bad_lines):
            self.cfg = self.cfg.replace(odometry="none")
            self.odometry_note = ("the log has no odometry (no Odometry topic and no /tf to the robot): running "
                                  "with --odometry none")
        self.range_notes = []
        self.cfg = effective_config(self.cfg, self.log, self.skip_bad_lines, self.range_notes)
        t_prev = time.perf_counter()
        if self.continue_from is not None:
            self._previous()
        t_prev = time.perf_counter() - t_prev
        t_lag = time.perf_counter()
        self.cfg, self.lag = measured_lag(self.cfg, self.log, self.skip_bad_lines)
        t_lag = time.perf_counter() - t_lag
        self.memory.mark("prepare")
        try:
            state = self._filter()
            t1 = time.perf_counter()
            metrics = self._write(state)
            metrics["stages_s"]["odometry_lag"] = t_lag
            if self.previous is not None:
                metrics["stages_s"]["earlier_run"] = t_prev
        finally:
            self.viz.close()
        metrics["wall_s"] = time.perf_counter() - t0
        metrics["stages_s"]["outputs"] = time.perf_counter() - t1
        self.memory.mark("written")
        metrics["memory"] = self.memory.as_dict()
        from rbpf.outputs import write_json

        write_json(os.path.join(self.out_dir, "metrics.json"), metrics)
        return metrics

    def _previous(self) -> None:
        """The earlier run to continue: its scans and corrected poses read, the new log's first pose found
        (where not given); the map's cells are the earlier run's."""
        from rbpf.continuation import Previous

        prev = Previous(self.continue_from, self.skip_bad_lines)
        if (prev.cfg.delta, prev.cfg.tileShift) != (self.cfg.delta, self.cfg.tileShift):
            self.range_notes.append(f"the map's cells are the earlier run's ({prev.cfg.delta:g} m)")
            self.cfg = self.cfg.replace(delta=prev.cfg.delta, tileShift=prev.cfg.tileShift)
        self.previous = prev
        if self.initial_pose is None:
            self.initial_pose, self.start_info = prev.first_pose(self.log, self.cfg, self.skip_bad_lines)
        else:
            self.start_info = {"how": "given (--initialPose)"}
        self.start_info.update(pose=[float(v) for v in self.initial_pose], folder=prev.folder, logs=prev.logs,
                               scans=len(prev.stamps), updates=int(prev.updates.size))

    def _place(self, pf, scan) -> None:
        """The particles round the new log's first pose on the earlier map (particle 0 on it)."""
        from rbpf.localize import SPREAD

        noise = pf.rng.standard_normal((pf.n, 3)) * np.asarray(SPREAD)
        noise[0] = 0.0
        pf.poses = self.initial_pose[None, :] + noise
        pf.last_odom = np.asarray(scan.odom, dtype=np.float64).copy()

    def _start(self, pf):
        """(the first scan to filter, the per-update history): 0 and empty, or where the checkpoint stopped."""
        if self.resume is None:
            return 0, {"neff": [], "scores": [], "ancestors": []}
        from rbpf import checkpoint

        meta, data = self.resume
        checkpoint.restore(pf, meta, data)
        return meta["next_scan"], {"neff": list(data["neff"]), "scores": list(data["scores"]),
                                   "ancestors": [int(a) for a in data["ancestors"]]}

    def _update(self, pf, scan, k, increments, history, bar):
        """One filter update and what is recorded of it (history, viewer, progress, checkpoint)."""
        info = pf.update(scan, k, increments)
        history["ancestors"].append(pf.tree.distinct_ancestors(pf.nodes, DEPLETION_DEPTH))
        history["neff"].append(info["neff"])
        history["scores"].append(float(np.mean(info["score"])))
        info["ancestors"] = history["ancestors"][-1]
        t_viz = time.perf_counter()
        self.viz.update(pf, scan, k, info)
        pf.times["viz"] = pf.times.get("viz", 0.0) + time.perf_counter() - t_viz
        bar.update(k + 1, updates=pf.updates, neff=info["neff"])
        if self.checkpoint_every > 0 and pf.updates % self.checkpoint_every == 0:
            self._checkpoint(pf, k + 1, history)

    def _filter(self) -> dict:
        from rbpf.filter import ParticleFilter

        cfg = self.cfg
        start_map = None if self.previous is None else self.previous.start_map(cfg)
        pf = ParticleFilter(cfg, sensor_model(cfg), np.random.default_rng(cfg.seed), start_map=start_map)
        start, history = self._start(pf)
        gate = Gate(cfg)
        jumps = OdometryJumps(cfg.odomJump)
        predict = ConstantVelocity(cfg) if cfg.odometry == "none" else None
        reader = motion_stream(self.log, cfg, self.skip_bad_lines)
        bar = progress_bar("run", self.log, cfg, self.progress)
        stamps, odom = [], []
        cache = ScanCache()
        online = None
        if cfg.closes_loops_online:
            from rbpf.onlineloops import FilterLoops

            online = FilterLoops(cfg, cache.items)
        # LLVM's code pages, read in to load the kernels, dropped once the kernels are loaded (rbpf.pages): a
        # process-wide change, made only when the caller asks (the CLI does, unless --keep-llvm-pages)
        pages = CompilerPages(self.release_compiler_pages)
        last_k = start - 1
        t_read = 0.0
        t = time.perf_counter()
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
            if k >= start:                      # resuming: the scans before replay the checks, no filtering
                last_k = k
                if due:
                    if self.previous is not None and pf.last_odom is None:
                        self._place(pf, scan)
                    self._update(pf, scan, k, increments, history, bar)
                    pages.check()
            stamps.append(scan.stamp_str)
            odom.append(scan.odom)
            cache.add(scan)
            if online is not None and due and k >= start:
                if cache.full:                  # the closer reads the kept scans: past the budget, the end's alone
                    self.online_note = "the log's scans outgrew the scan store: loops closed at the end only"
                    online = None
                else:
                    online.after_update(pf)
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
        self.memory.mark("filter", particle_maps_allocated=pf.grids.pool.nbytes + pf.grids.lo.nbytes,
                         particle_maps_in_use=pf.grids.nbytes_in_use(), scan_store=cache.nbytes,
                         path_tree=pf.tree.nbytes, loop_closer=None if online is None else online.nbytes)
        if online is not None:
            pf.times["loops_online"] = online.seconds
            online.release()           # its graph, points and local maps: the final map takes their memory
        self.online = online
        if hasattr(reader, "seconds"):            # kiss-icp odometry (inside the read time)
            pf.times["odometry"] = reader.seconds
        return {"pf": pf, "stamps": stamps, "odom": np.array(odom), "neff": np.array(history["neff"]),
                "scores": np.array(history["scores"]), "stats": reader.stats, "ancestors": history["ancestors"],
                "jumps": jumps.jumps, "scans": self.log if cache.full else cache.items}

    def _checkpoint(self, pf, next_scan, history):
        from rbpf import checkpoint

        t0 = time.perf_counter()
        checkpoint.save(self.out_dir, pf, next_scan, history, self.cfg.to_toml(), self.log)
        pf.times["checkpoints"] = pf.times.get("checkpoints", 0.0) + time.perf_counter() - t0

    def _refine(self, grids, upd, upd_scans, traj, st, gate=None):
        """Round 1: the final map's own scans against it, the scans between updates composed from them with
        odometry; round 2: every scan against the map of the final map's scans at their refined poses.
        ``gate``: (m, rad) for both rounds, None for rbpf.refine's (scripts/refine_gates.py tries others)."""
        cfg, model = self.cfg, sensor_model(self.cfg)
        self.refinement = {"update_scans": {}, "every_scan": {}}
        refined = refine_trajectory(grids, upd, traj[upd_scans], cfg, model, self.skip_bad_lines,
                                    report=self.refinement["update_scans"], gate=gate)
        traj = compose_trajectory(upd_scans, refined, st["odom"])
        again = map_along(upd, cfg, refined, log_odds=False)
        return refine_trajectory(again, st["scans"], traj, cfg, model, self.skip_bad_lines,
                                 report=self.refinement["every_scan"], gate=gate)

    def _picture(self, prob, origin, traj, st) -> None:
        """trajectory.png: the map, the corrected trajectory over it and, thin, the motion input's own path."""
        from rbpf.plots import trajectory_plot

        cfg = self.cfg
        paths = []
        if cfg.odometry != "none":
            name = "odometry" if cfg.odometry == "wheel" else f"{cfg.odometry} odometry"
            paths.append((f"{name} (as logged, from the same start)", np.asarray(st["odom"])[:, :2], "tab:green", 0.5))
        paths.append(("corrected trajectory", np.asarray(traj)[:, :2], "tab:red", 0.9))
        length = float(np.sum(np.hypot(*np.diff(np.asarray(traj)[:, :2], axis=0).T))) if len(traj) > 1 else 0.0
        title = f"{os.path.basename(self.log)}: {len(traj)} scans, {length:.0f} m of path, map {cfg.delta:g} m cells"
        trajectory_plot(os.path.join(self.out_dir, "trajectory.png"), prob, origin, cfg.delta, paths, title)

    def _write(self, st) -> dict:
        from rbpf.maps import dense_map, map_quality
        from rbpf.outputs import crop_to_evidence, write_map, write_text, write_trajectory

        pf, cfg = st["pf"], self.cfg
        if pf.updates == 0:
            raise InputError(f"{self.log}: interrupted before the first scan was processed; nothing to write")
        best = pf.best()
        upd_scans, upd_poses = pf.tree.path(pf.nodes[best])
        if self.previous is not None:           # the earlier log's scans in front: the outputs cover both
            st, upd_scans, upd_poses = self.previous.join(st, upd_scans, upd_poses, cfg, self.skip_bad_lines)
        traj = compose_trajectory(upd_scans, upd_poses, st["odom"])
        write_trajectory(self.out_dir, st["stamps"], traj)
        if cfg.closes_loops or cfg.refineScans:
            # the filter's own poses (the best path, scans between updates composed with odometry) stay in
            # trajectory.online.txt; the rest builds on them
            write_trajectory(self.out_dir, st["stamps"], traj, name="trajectory.online")
        kept = []

        def upd_scans_read():
            """The updates' scans, read once for the loop closure and the refinement."""
            if not kept:
                kept.append(subset(st["scans"], upd_scans, cfg, self.skip_bad_lines))
            return kept[0]

        loops_info = None
        if cfg.closes_loops:
            from rbpf.loops import close_loops

            t0 = time.perf_counter()
            upd_poses, loops_info = close_loops(upd_poses, upd_scans_read(), cfg.maxRange, cfg.maxUrange)
            traj = compose_trajectory(upd_scans, upd_poses, st["odom"])
            write_trajectory(self.out_dir, st["stamps"], traj)
            pf.times["loops"] = time.perf_counter() - t0
            self.memory.mark("loops")
        # the particles' maps are done with (the viewer's last frame reads the paths, not the maps): their memory
        # goes back before the final map and the refinement take theirs
        pf.drop_maps()
        t0 = time.perf_counter()
        grids = final_map(st["scans"], cfg, upd_scans, upd_poses, self.skip_bad_lines)
        built = None
        if cfg.mapModel == "forward":
            # the MAP map of the beam model from the same scans and poses; the refinement matches against it
            from rbpf.forwardmap import build, restate

            built = build(grids, upd_scans_read(), upd_poses, cfg)
            restate(grids, built)
        pf.times["final_map"] = time.perf_counter() - t0
        self.memory.mark("final_map", cells=grids.pool.nbytes + grids.lo.nbytes,
                         rays=None if built is None else sum(a.nbytes for a in built.rays))
        if cfg.refineScans:
            t1 = time.perf_counter()
            traj = self._refine(grids, upd_scans_read(), upd_scans, traj, st)
            write_trajectory(self.out_dir, st["stamps"], traj)
            pf.times["refine"] = time.perf_counter() - t1
            self.memory.mark("refine")
        prob, origin = crop_to_evidence(*((built.prob, built.origin) if built else dense_map(grids, 0)), cfg.delta)
        info = write_map(self.out_dir, prob, origin, cfg.delta)
        forward = None
        if built is not None:
            from rbpf.forwardmap import write_residuals

            stamps = [st["stamps"][int(k)] for k in upd_scans]
            forward = {**built.info, **write_residuals(self.out_dir, built, stamps, cfg.delta)}
        self._picture(prob, origin, traj, st)
        last = int(upd_scans[-1])
        self.viz.finish(pf, last, float(st["stamps"][last]), prob, origin, cfg.delta)
        write_text(os.path.join(self.out_dir, "config.toml"), cfg.to_toml())
        return {**run_metrics(self, st, best, loops_info, info, map_quality(prob)), "forward_model": forward}
