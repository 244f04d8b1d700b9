"""rbpf: 2D laser SLAM with a Rao-Blackwellized particle filter over copy-on-write occupancy grids."""

__version__ = "0.1.0"
