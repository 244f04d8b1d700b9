"""The beams of the scans a run has read, kept for the steps after the filter, and the scans again from a log
where they were not kept."""

from __future__ import annotations

import os

import numpy as np

from rbpf.logs import open_log


SCAN_CACHE_BYTES = 512 << 20   # the beams a run keeps for the steps after the filter (a 180-beam log: 1 MB per 1400 scans)


class ScanCache:
    """The beams of every scan a run has read, so that the steps after the filter (final map, refinement) need
    not parse the log again: the float32 ranges end to end in chunks of CHUNK values, each distinct angle array
    once, a row of (chunk, start, beams, angle array) and the laser pose a scan. Past ``budget``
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


def scan_source(scans, cfg, skip_bad_lines):
    """An iterable of scans: ``scans`` itself, or the log it names read anew."""
    if isinstance(scans, (str, os.PathLike)):
        return open_log(scans, skip_bad_lines=skip_bad_lines, **cfg.source_options())
    return scans


def subset(scans, which, cfg, skip_bad_lines):
    """The scans with the (increasing) indices ``which``."""
    want = set(int(k) for k in which)
    return [s for k, s in enumerate(scan_source(scans, cfg, skip_bad_lines)) if k in want]
