"""rbpf: 2D laser SLAM with a Rao-Blackwellized particle filter over copy-on-write occupancy grids."""

from rbpf.kernelcache import ensure_fresh as _ensure_fresh

__version__ = "0.1.0"

from rbpf.api import Result, evaluate, open_log, run  # noqa: E402  (the Python interface; compiles nothing)

__all__ = ["Result", "evaluate", "open_log", "run"]

_ensure_fresh()   # numba's cached kernels are dropped when any source of rbpf or scanmatch changed
