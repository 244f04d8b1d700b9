"""A progress line on stderr for long logs; silent when stderr is not a terminal."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, label: str, enabled: bool | None = None, every: float = 0.25):
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.every = every
        self.t0 = time.perf_counter()
        self._last = 0.0
        self.count = 0

    def update(self, count: int, **extra) -> None:
        self.count = count
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < self.every:
            return
        self._last = now
        rate = count / max(now - self.t0, 1e-9)
        tail = "".join(f"  {k} {v:.1f}" if isinstance(v, float) else f"  {k} {v}" for k, v in extra.items())
        sys.stderr.write(f"\r{self.label}: {count} scans  {rate:.0f} scans/s{tail}   ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
