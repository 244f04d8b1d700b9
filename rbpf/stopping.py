"""Stopping a run cleanly on Ctrl-C or SIGTERM: the run checks a flag after every scan."""

from __future__ import annotations


class StopFlag:
    """Set by Ctrl-C or SIGTERM (see :func:`interruptible`); a run checks it after every scan and stops there,
    writing what it computed so far."""

    def __init__(self):
        self.signal_name = None

    def __bool__(self):
        return self.signal_name is not None


def interruptible():
    """A context that yields a :class:`StopFlag` which SIGINT and SIGTERM set, for the duration of a run."""
    import contextlib
    import signal

    @contextlib.contextmanager
    def ctx():
        flag = StopFlag()

        def handler(signum, frame):
            if flag:                       # a second signal: stop now
                raise KeyboardInterrupt
            flag.signal_name = signal.Signals(signum).name

        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            for s in old:
                signal.signal(s, handler)
        except ValueError:  # not the main thread
            old = {}
        try:
            yield flag
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    return ctx()
