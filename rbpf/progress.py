"""A progress bar on stderr for long logs (tqdm): scans done of the total, rate and time left; silent when
stderr is not a terminal. On a first run it says the kernels are being compiled."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, label: str, enabled: bool | None = None, every: float = 0.25, total: int | None = None):
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.every = every
        self._last = 0.0
        self.count = 0
        self._bar = None
        if self.enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=label, unit="scan", file=sys.stderr, dynamic_ncols=True,
                             mininterval=every, leave=True)

    def update(self, count: int, **extra) -> None:
        step = count - self.count
        self.count = count
        if self._bar is None:
            return
        now = time.perf_counter()
        if extra and now - self._last >= self.every:
            self._last = now
            self._bar.set_postfix({k: f"{v:.1f}" if isinstance(v, float) else v for k, v in extra.items()},
                                  refresh=False)
        self._bar.update(step)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def compile_notice(enabled: bool | None = None) -> None:
    """On a terminal, before a first run: the kernels compile once, which takes a while."""
    from rbpf.kernelcache import cache_files, package_dirs

    if (sys.stderr.isatty() if enabled is None else enabled) and not cache_files(package_dirs()):
        sys.stderr.write("compiling the numba kernels once (about a minute on 2 cores); later runs start at once\n")
        sys.stderr.flush()
