"""Handing memory pages back to the system: ``madvise`` from Python (:func:`madvise_function`), for the pool's
old rows as it grows (rbpf.grid) and for the compiler's code pages once numba has loaded the kernels
(:class:`CompilerPages`).

numba links even its cached kernels with LLVM, and doing so reads much of LLVM's code into memory: about
50-75 MB of ``libllvmlite.so`` stays resident for the rest of the run (a fifth of a 300-particle run's peak),
though the kernels, once loaded, never run a line of it. On Linux, ``madvise(MADV_PAGEOUT)`` asks the kernel
to drop those pages now rather than under memory pressure. They are clean pages of a file, so nothing is
written anywhere, and if numba compiles or loads a kernel later they are read back from the file (a kernel
loaded for the first time mid-run does that; :class:`CompilerPages` drops them again after it). Pages the
loader wrote to (relocations) are private and dirty; the kernel keeps them, as there is no file to reread
them from, so the call is safe on them. Elsewhere (not Linux, a kernel before 5.4) this does nothing.
"""

from __future__ import annotations

import ctypes
import os
import sys

MADV_PAGEOUT = 21        # linux/mman.h, since Linux 5.4
LIBRARY = "libllvmlite"  # the shared object whose mappings are dropped
REGROWTH = 4 << 20       # file-backed resident bytes regained since the last drop that trigger another


def madvise_function():
    """libc's ``madvise(addr, length, advice)`` (0 on success), or None where it is not available (not Linux,
    no libc)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        f = libc.madvise
    except (OSError, AttributeError):
        return None
    f.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    f.restype = ctypes.c_int
    return f


def _ranges(pattern: str):
    """(start, end) of this process's mappings whose path contains ``pattern``."""
    with open("/proc/self/maps") as f:
        for line in f:
            parts = line.split()
            if len(parts) >= 6 and pattern in parts[5]:
                lo, hi = parts[0].split("-")
                yield int(lo, 16), int(hi, 16)


class CompilerPages:
    """Drops LLVM's resident code pages when they have grown back (call :meth:`check` between updates)."""

    def __init__(self, enabled: bool = True, regrowth: int = REGROWTH):
        self._madvise = madvise_function() if enabled else None
        self.enabled = self._madvise is not None
        self.regrowth = int(regrowth)
        self.released = 0          # times the pages were dropped
        self._page = os.sysconf("SC_PAGE_SIZE") if self.enabled else 4096
        self._mark = -1

    def _file_resident(self) -> int:
        """Resident bytes backed by files or shared memory (the third field of /proc/self/statm)."""
        with open("/proc/self/statm") as f:
            return int(f.read().split()[2]) * self._page

    def check(self) -> bool:
        """Drops the pages if the file-backed resident set grew by ``regrowth`` bytes since the last drop (or
        this is the first call); True if it dropped them."""
        if not self.enabled:
            return False
        try:
            now = self._file_resident()
            if self._mark >= 0 and now < self._mark + self.regrowth:
                return False
            for lo, hi in _ranges(LIBRARY):
                if self._madvise(lo, hi - lo, MADV_PAGEOUT) != 0:
                    self.enabled = False      # EINVAL: a kernel without MADV_PAGEOUT
                    return False
            self._mark = self._file_resident()
        except OSError:
            self.enabled = False
            return False
        self.released += 1
        return True


def page_release():
    """A function that gives the whole pages of a C-contiguous array's memory back to the system
    (madvise(MADV_DONTNEED) on Linux; later reads see zeros), or None where that is not available."""
    import mmap as _mmap

    madvise = madvise_function()
    if madvise is None:
        return None
    page = _mmap.PAGESIZE

    def release(a) -> None:
        start = a.ctypes.data
        end = start + a.nbytes
        lo = -(-start // page) * page
        hi = (end // page) * page
        if hi > lo:
            madvise(lo, hi - lo, 4)   # MADV_DONTNEED

    return release
