"""CompilerPages: LLVM's code pages leave the resident set, and numba still runs and compiles afterwards.

Measured in a fresh interpreter: in this one, an earlier test's run may have dropped the pages already."""

import json
import subprocess
import sys

import pytest

from rbpf.pages import CompilerPages

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="madvise(MADV_PAGEOUT) is Linux's")

CHILD = r'''
import json
import numpy as np
from numba import njit
from rbpf.pages import LIBRARY, CompilerPages


def resident():
    """(resident kB, of which clean and mapped by this process alone) of LLVM's mappings: MADV_PAGEOUT drops
    the latter (pages another process maps too stay)."""
    rss = private = 0
    inside = False
    with open("/proc/self/smaps") as f:
        for line in f:
            head = line.split()
            if head and "-" in head[0] and not head[0].endswith(":"):
                inside = len(head) >= 6 and LIBRARY in head[5]
            elif inside and line.startswith("Rss:"):
                rss += int(head[1])
            elif inside and line.startswith("Private_Clean:"):
                private += int(head[1])
    return rss, private


@njit
def twice(a):
    return 2.0 * a


out = {"first": float(twice(np.float64(1.5)))}       # LLVM has compiled something: its pages are resident
out["before"] = resident()
pages = CompilerPages(regrowth=64 << 10)             # a small compile reads back less than the run's 4 MB
out["dropped"] = pages.check()
out["after"] = resident()
out["again_at_once"] = pages.check()


@njit
def fresh(a, b):                                     # compiling after the drop reads pages back
    return a * b + 1.0


out["fresh"] = float(fresh(np.float64(2.0), np.float64(3.0)))
out["twice"] = float(twice(np.float64(4.0)))
out["compiled"] = resident()
out["dropped_again"] = pages.check()
out["released"] = pages.released
print("RESULT " + json.dumps(out))
'''


def test_pages_dropped_and_numba_still_works():
    p = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    r = json.loads([ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1][7:])
    (before, own), (after, own_after) = r["before"], r["after"]
    assert r["first"] == 3.0 and before > 1024, "libllvmlite is loaded and partly resident"
    if own < 1024:
        pytest.skip(f"another process maps the same pages ({before} kB resident, {own} kB this process's alone)")
    assert r["dropped"]
    assert own_after < own / 4 and after <= before - (own - own_after), r
    assert not r["again_at_once"], "nothing grew back, so no second drop"
    assert r["fresh"] == 7.0 and r["twice"] == 8.0
    assert r["compiled"][0] > after
    assert r["dropped_again"], "a compile brought pages back: they are dropped again"
    assert r["released"] == 2


def test_disabled_does_nothing():
    pages = CompilerPages(enabled=False)
    assert not pages.check() and pages.released == 0
