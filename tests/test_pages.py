"""CompilerPages: LLVM's code pages leave the resident set, and numba still runs and compiles afterwards.

Measured in a fresh interpreter: in this one, an earlier test's run may have dropped the pages already."""

import json
import subprocess
import sys

import pytest

from rbpf.pages import LIBRARY, CompilerPages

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


import llvmlite
out = {"first": float(twice(np.float64(1.5)))}       # LLVM has compiled something: its pages are resident
out["llvmlite"] = llvmlite.__file__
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


def _private_llvmlite(root):
    """A copy of llvmlite under ``root`` whose shared object no other process maps (another test worker's
    numba maps the installed one, and MADV_PAGEOUT leaves shared pages alone): its files are links to the
    installed ones but for the shared object, copied."""
    import os
    import shutil

    import llvmlite

    src = os.path.dirname(llvmlite.__file__)
    for d, _, files in os.walk(src):
        dst = os.path.join(root, "llvmlite", os.path.relpath(d, src))
        os.makedirs(dst, exist_ok=True)
        for f in files:
            if f.startswith(LIBRARY):      # written back to disk, so that its pages count as clean
                shutil.copy2(os.path.join(d, f), os.path.join(dst, f))
                with open(os.path.join(dst, f), "rb") as fh:
                    os.fsync(fh.fileno())
            else:
                os.symlink(os.path.join(d, f), os.path.join(dst, f))
    return root


def test_pages_dropped_and_numba_still_works(tmp_path):
    import os
    import shutil

    path = os.pathsep.join([str(_private_llvmlite(tmp_path)), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    try:
        p = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=300,
                           env=dict(os.environ, PYTHONPATH=path))
    finally:
        shutil.rmtree(tmp_path / "llvmlite")       # 180 MB
    assert p.returncode == 0, p.stderr
    r = json.loads([ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1][7:])
    (before, own), (after, own_after) = r["before"], r["after"]
    assert r["llvmlite"].startswith(str(tmp_path)), "the child runs on the private copy"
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
