"""What a job settles before it reads the log for real: which log, the ranges and the odometry's time offset
it measures from the log, whether the log has odometry at all, the sensor model and the progress bar."""

from __future__ import annotations

import dataclasses
import functools
import os

from rbpf.config import Config
from rbpf.logs import open_log, range_choice


def sample_log_path() -> str:
    """The bundled sample log (made by ``rbpf simulate``)."""
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.join(here, "data", "sample.clf.gz")


def resolve_log(log) -> str:
    return os.fspath(log) if log else sample_log_path()


def motion_stream(log: str, cfg: Config, skip_bad_lines: bool = False):
    """The log's scans with the chosen motion input (time-shifted wheel odometry where odomLag says), as the
    filter reads them."""
    from rbpf.odometry import odometry_stream

    reader = open_log(log, skip_bad_lines=skip_bad_lines, **cfg.source_options())
    if cfg.odomLag and cfg.uses_wheels:
        from rbpf.lag import LaggedOdometry

        reader = LaggedOdometry(reader, cfg.odomLag)   # the wheels' clock set to the laser's
    return odometry_stream(reader, cfg)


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
    est = _lag_estimate(_identity(log), skip_bad_lines, tuple(sorted(cfg.source_options().items())), cfg.maxRange,
                        cfg.maxUrange)
    return cfg.replace(odomLag=est.seconds), dataclasses.replace(est)


def _identity(log: str):
    """(path, sizes, modification times) of a log file, or of the files of a bag folder."""
    try:
        files = [os.path.join(log, f) for f in sorted(os.listdir(log))] if os.path.isdir(log) else [log]
        stats = [os.stat(f) for f in files]
    except OSError:
        return (log, None, None)
    return (os.path.realpath(log), tuple(st.st_size for st in stats), tuple(st.st_mtime_ns for st in stats))


@functools.lru_cache(maxsize=16)
def _lag_estimate(key, skip_bad_lines, source_options, max_range, max_urange):
    """The odometry lag of the log ``key`` = (path, size, modification time), measured once a process: a
    second run on the same, unchanged log (the Python API's, a parameter sweep's) takes the same figure."""
    from rbpf import lag

    reader = open_log(key[0], skip_bad_lines=skip_bad_lines, **dict(source_options))
    return lag.estimate(reader, max_range, max_urange)


def progress_bar(label, log, cfg, enabled):
    """The progress bar of a job over the whole log, its total counted only when it is shown."""
    import sys

    from rbpf.logs import count_scans
    from rbpf.progress import Progress

    show = sys.stderr.isatty() if enabled is None else bool(enabled)
    return Progress(label, show, total=count_scans(log, **cfg.source_options()) if show else None)


def has_odometry(log: str, cfg: Config, skip_bad_lines: bool) -> bool:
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

