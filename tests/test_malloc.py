import platform

import numpy as np
import pytest

from rbpf.pipeline import MMAP_THRESHOLD, map_large_blocks


def _heap_size():
    """Bytes of the process's brk heap."""
    with open("/proc/self/maps") as f:
        for line in f:
            if line.rstrip().endswith("[heap]"):
                a, b = line.split()[0].split("-")
                return int(b, 16) - int(a, 16)
    return 0


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_large_blocks_do_not_grow_the_heap_after_a_large_free():
    """Once a run has set it, blocks of MMAP_THRESHOLD bytes or more are mappings of their own even after a
    larger block was freed: 16 MB of such blocks leave the heap as it was (with glibc's adaptive threshold, in
    a process that never set it, the heap grows by about 16 MB)."""
    assert map_large_blocks()
    big = np.ones(16 << 20, dtype=np.uint8)     # freed, it would raise glibc's adaptive threshold to 16 MB
    del big
    h0 = _heap_size()
    blocks = [np.ones(2 * MMAP_THRESHOLD, dtype=np.uint8) for _ in range(64)]
    assert _heap_size() - h0 < 2 << 20, (_heap_size() - h0)
    assert sum(b.nbytes for b in blocks) == 16 << 20
