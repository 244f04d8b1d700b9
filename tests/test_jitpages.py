"""CompilerPages: LLVM's code pages leave the resident set, and numba still runs and compiles afterwards."""

import sys

import numpy as np
import pytest
from numba import njit

from rbpf.jitpages import LIBRARY, CompilerPages

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="madvise(MADV_PAGEOUT) is Linux's")


def _resident(pattern):
    """(resident kB, of which clean and mapped by this process alone) of the mappings of ``pattern``, from
    /proc/self/smaps: MADV_PAGEOUT drops the latter (pages another process maps too stay)."""
    rss = private = 0
    inside = False
    with open("/proc/self/smaps") as f:
        for line in f:
            head = line.split()
            if head and "-" in head[0] and not head[0].endswith(":"):
                inside = len(head) >= 6 and pattern in head[5]
            elif inside and line.startswith("Rss:"):
                rss += int(head[1])
            elif inside and line.startswith("Private_Clean:"):
                private += int(head[1])
    return rss, private


@njit
def _twice(a):
    return 2.0 * a


def test_pages_dropped_and_numba_still_works():
    assert float(_twice(np.float64(1.5))) == 3.0   # LLVM has compiled something: its pages are resident
    before, own = _resident(LIBRARY)
    assert before > 1024, "libllvmlite is loaded and partly resident"
    if own < 1024:
        pytest.skip(f"another process maps the same pages ({before} kB resident, {own} kB this process's alone)")
    pages = CompilerPages(regrowth=64 << 10)   # a small compile reads back less than the run's 4 MB
    assert pages.check()
    after, own_after = _resident(LIBRARY)
    assert own_after < own / 4 and after <= before - (own - own_after), (before, own, after, own_after)
    assert not pages.check(), "nothing grew back, so no second drop"

    @njit
    def fresh(a, b):              # compiling after the drop reads the pages back
        return a * b + 1.0

    assert float(fresh(np.float64(2.0), np.float64(3.0))) == 7.0
    assert float(_twice(np.float64(4.0))) == 8.0
    assert _resident(LIBRARY)[0] > after
    assert pages.check(), "a compile brought the pages back: they are dropped again"
    assert pages.released == 2


def test_disabled_does_nothing():
    pages = CompilerPages(enabled=False)
    assert not pages.check() and pages.released == 0
