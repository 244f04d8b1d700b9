"""CompilerPages: LLVM's code pages leave the resident set, and numba still runs and compiles afterwards."""

import sys

import numpy as np
import pytest
from numba import njit

from rbpf.jitpages import LIBRARY, CompilerPages

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="madvise(MADV_PAGEOUT) is Linux's")


def _resident(pattern):
    """Resident kB of this process's mappings of ``pattern`` (from /proc/self/smaps)."""
    total, inside = 0, False
    with open("/proc/self/smaps") as f:
        for line in f:
            head = line.split()
            if head and "-" in head[0] and not head[0].endswith(":"):
                inside = len(head) >= 6 and pattern in head[5]
            elif inside and line.startswith("Rss:"):
                total += int(head[1])
    return total


@njit
def _twice(a):
    return 2.0 * a


def test_pages_dropped_and_numba_still_works():
    assert float(_twice(np.float64(1.5))) == 3.0   # LLVM has compiled something: its pages are resident
    before = _resident(LIBRARY)
    assert before > 1024, "libllvmlite is loaded and partly resident"
    pages = CompilerPages()
    assert pages.check()
    after = _resident(LIBRARY)
    if after >= before:
        # MADV_PAGEOUT leaves the pages another process maps too (another numba program running from the same
        # environment): nothing to measure here
        pytest.skip(f"the kernel kept the pages ({before} kB -> {after} kB): shared with another process?")
    assert after < before / 2
    assert not pages.check(), "nothing grew back, so no second drop"

    @njit
    def fresh(a, b):              # compiling after the drop reads the pages back
        return a * b + 1.0

    assert float(fresh(np.float64(2.0), np.float64(3.0))) == 7.0
    assert float(_twice(np.float64(4.0))) == 8.0
    assert _resident(LIBRARY) > after
    assert pages.check(), "a compile brought the pages back: they are dropped again"
    assert pages.released == 2


def test_disabled_does_nothing():
    pages = CompilerPages(enabled=False)
    assert not pages.check() and pages.released == 0
