"""The numba cache keyed on the kernels' sources.

numba caches a compiled kernel beside its source (``cache=True``) and checks only that source file's stamp:
a caller in one file that inlines a kernel from another keeps its stale machine code when the other file
changes. So the cached kernels of rbpf and scanmatch are kept only while every source of both packages is
what it was when they were compiled: a hash of the sources is stored beside the cache, and when it differs
the cached kernels are deleted (numba then compiles them afresh, once).
"""

from __future__ import annotations

import glob
import hashlib
import os

STAMP = "rbpf-sources.sha256"


def package_dirs() -> list:
    here = os.path.dirname(os.path.abspath(__file__))
    return [here, os.path.join(os.path.dirname(here), "scanmatch")]


def source_key(dirs) -> str:
    """sha256 over every ``.py`` file below ``dirs`` (relative path and contents, in sorted order)."""
    h = hashlib.sha256()
    for d in dirs:
        files = sorted(glob.glob(os.path.join(d, "**", "*.py"), recursive=True))
        for f in files:
            h.update(os.path.relpath(f, os.path.dirname(d)).encode())
            h.update(b"\0")
            with open(f, "rb") as fh:
                h.update(fh.read())
            h.update(b"\0")
    return h.hexdigest()


def cache_files(dirs) -> list:
    """numba's index and data files of the kernels below ``dirs``."""
    out = []
    for d in dirs:
        for ext in ("nbi", "nbc"):
            out += glob.glob(os.path.join(d, "**", "__pycache__", f"*.{ext}"), recursive=True)
    return sorted(out)


def ensure_fresh(dirs=None) -> bool:
    """Delete the cached kernels when the sources changed since they were cached; True when it did. Does
    nothing where the package folder cannot be written (numba then caches elsewhere, or not at all)."""
    dirs = package_dirs() if dirs is None else list(dirs)
    stamp = os.path.join(dirs[0], "__pycache__", STAMP)
    key = source_key(dirs)
    try:
        with open(stamp) as f:
            if f.read().strip() == key:
                return False
    except OSError:
        pass
    try:
        os.makedirs(os.path.dirname(stamp), exist_ok=True)
        for f in cache_files(dirs):
            os.remove(f)
        tmp = f"{stamp}.{os.getpid()}.tmp"
        with open(tmp, "w") as f:
            f.write(key + "\n")
        os.replace(tmp, stamp)
    except OSError:
        return False
    return True
