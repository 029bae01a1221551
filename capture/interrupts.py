"""Interrupts of long CLI jobs (simulate, train): SIGTERM treated as Ctrl-C, and an interrupt
recognised behind the exception it surfaced as."""
from __future__ import annotations

from contextlib import contextmanager


@contextmanager
def sigterm_as_interrupt():
    """``with sigterm_as_interrupt():`` SIGTERM raises KeyboardInterrupt in the main thread, as
    Ctrl-C does (one line, the output left as an interrupt leaves it, exit code 130); the
    previous handler is restored on leaving."""
    import signal

    def on_term(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def interrupted(e: BaseException) -> bool:
    """Whether ``e`` is, or was caused by, an interrupt (Ctrl-C, or SIGTERM through
    ``sigterm_as_interrupt``): a KeyboardInterrupt during a C extension's first import (Open3D's,
    loaded lazily mid-run) surfaces as ImportError("initialization failed") chained to it."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False
