"""Where a run's memory goes, for metrics.json's ``memory``: at the end of each stage the process's resident
set and its peak so far (a stage whose end shows a higher peak than the stage before it is where the peak
rose), and beside them the bytes the run's own structures hold at that point."""

from __future__ import annotations

import os
import resource
import sys

MB = float(1 << 20)


def resident_mb() -> float:
    """The process's resident set now (MB; 0 where /proc is not there)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / MB
    except (OSError, ValueError, IndexError):
        return 0.0


def peak_mb() -> float:
    """The process's peak resident set so far (MB): ru_maxrss, which Linux counts in KB and macOS in bytes."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / MB if sys.platform == "darwin" else peak / 1024.0


class MemoryLog:
    """``mark(stage, **held)`` at the end of each stage: the resident set, the peak so far, and ``held`` (bytes
    of named structures, reported in MB)."""

    def __init__(self):
        self.stages = {}

    def mark(self, stage: str, **held) -> None:
        row = {"resident_mb": round(resident_mb(), 1), "peak_so_far_mb": round(peak_mb(), 1)}
        row.update({f"{k}_mb": round(v / MB, 1) for k, v in held.items() if v is not None})
        self.stages[stage] = row

    def as_dict(self) -> dict:
        return dict(self.stages)
