"""rbpf: 2D laser SLAM with a Rao-Blackwellized particle filter over copy-on-write occupancy grids."""

from rbpf.kernelcache import ensure_fresh as _ensure_fresh

__version__ = "0.1.0"

_ensure_fresh()   # numba's cached kernels are dropped when any source of rbpf or scanmatch changed
