"""The Python interface: what the command line does, as functions that return arrays.

    import rbpf
    result = rbpf.run("intel.clf", linearUpdate=0.5, angularUpdate=0.5)
    result.trajectory                      # (N, 3) x, y, theta for every scan, result.stamps their times
    result.map, result.origin, result.resolution     # occupancy probability (NaN: never seen), row 0 lowest y
    rbpf.evaluate(result, "intel.relations")         # {"trans_mean": ..., "rot_mean": ..., ...}

Nothing here compiles a kernel until a function that needs one is called.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import numpy as np


@dataclass
class Result:
    """What ``rbpf run`` writes, read back: ``out`` is the folder it went to (None when it was temporary)."""

    stamps: list
    trajectory: np.ndarray
    online: np.ndarray | None
    map: np.ndarray
    origin: tuple
    resolution: float
    metrics: dict
    out: str | None


def _config(config, parameters):
    from rbpf.config import Config

    if isinstance(config, Config):
        cfg = config
    else:
        cfg = Config.load(config) if config is not None else Config()
    if not parameters:
        return cfg
    given = Config.from_dict(parameters, "rbpf.run()")      # unknown names and bad values fail here
    return cfg.replace(**{k: getattr(given, k) for k in parameters})


def _read(out, metrics, keep) -> Result:
    from rbpf.outputs import read_map, read_trajectory

    stamps, poses = read_trajectory(os.path.join(out, "trajectory.txt"))
    online_path = os.path.join(out, "trajectory.online.txt")
    online = read_trajectory(online_path)[1] if os.path.exists(online_path) else None
    prob, origin, resolution = read_map(os.path.join(out, "map.yaml"))
    return Result(list(stamps), poses, online, prob, tuple(origin), resolution, metrics, out if keep else None)


def run(log=None, out=None, *, config=None, progress: bool | None = False, skip_bad_lines: bool = False,
        visualizer=None, stop=None, checkpoint_every: int = 0, resume: bool = False,
        release_compiler_pages: bool = False, continue_from=None, initial_pose=None, **parameters) -> Result:
    """The particle filter over ``log`` (a CARMEN log or a ROS bag; None: the bundled sample), with the
    parameters of ``rbpf run`` as keywords (``particles=60``) or a TOML file ``config``, or a
    :class:`rbpf.config.Config`. The outputs go to ``out`` as on the command line; without it, to a temporary
    folder removed afterwards. ``visualizer`` (:mod:`rbpf.viz`), ``stop`` (:mod:`rbpf.stopping`),
    ``checkpoint_every`` and ``resume`` (continue the run checkpointed in ``out``), ``continue_from`` (extend
    the map of the earlier run whose outputs are in that folder with ``log``) and ``initial_pose`` (``log``'s
    first pose on that map; found by global localization without it) are the CLI's options;
    ``release_compiler_pages`` hands LLVM's code pages back to the system once the kernels are loaded (a
    change to the whole process: :mod:`rbpf.pages`)."""
    from rbpf.pipeline import RunJob

    cfg = _config(config, parameters)
    options = dict(progress=progress, skip_bad_lines=skip_bad_lines, visualizer=visualizer, stop=stop,
                   checkpoint_every=checkpoint_every, resume=resume, release_compiler_pages=release_compiler_pages,
                   continue_from=continue_from, initial_pose=initial_pose)
    if out is not None:
        return _read(os.fspath(out), RunJob(log, out, cfg, **options).run(), True)
    with tempfile.TemporaryDirectory(prefix="rbpf-") as tmp:
        folder = os.path.join(tmp, "out")
        return _read(folder, RunJob(log, folder, cfg, **options).run(), False)


def open_log(path=None, **options):
    """The scans of a log (None: the bundled sample), in the order taken: objects with ``stamp``, ``ranges``,
    ``angles``, ``laser_pose`` and ``odom``. Options as :func:`rbpf.logs.open_log`."""
    from rbpf.logs import open_log as _open
    from rbpf.prepare import resolve_log

    return _open(resolve_log(path), **options)


def evaluate(trajectory, relations) -> dict:
    """The relative-pose error (Kuemmerle et al. 2009) of ``trajectory`` (a :class:`Result`, a trajectory
    file, or ``(stamps, poses)``) against ``relations`` (a relations file)."""
    from rbpf.accuracy import evaluate as _evaluate, read_relations
    from rbpf.outputs import read_trajectory

    if isinstance(trajectory, Result):
        stamps, poses = trajectory.stamps, trajectory.trajectory
    elif isinstance(trajectory, (str, os.PathLike)):
        stamps, poses = read_trajectory(trajectory)
    else:
        stamps, poses = trajectory
    return _evaluate(list(stamps), np.asarray(poses, dtype=np.float64), read_relations(relations))
