"""capture.interrupts: an interrupt is recognised behind the exception it surfaced as, and
SIGTERM is turned into one (a real signal to this process)."""
from __future__ import annotations

import os
import signal

import pytest

from capture.interrupts import interrupted, sigterm_as_interrupt


def _chained() -> ImportError:
    """An ImportError raised while handling a KeyboardInterrupt, as a C extension's import
    interrupted by Ctrl-C reports it."""
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as k:
            raise ImportError("initialization failed") from k
    except ImportError as e:
        return e


def test_an_interrupt_behind_another_exception_is_recognised():
    assert interrupted(KeyboardInterrupt())
    assert interrupted(_chained())
    assert not interrupted(ImportError("no module named foo"))
    e = ValueError("a")
    e.__context__ = e                       # a cycle does not loop
    assert not interrupted(e)


def test_sigterm_raises_keyboard_interrupt_until_restored():
    old = signal.getsignal(signal.SIGTERM)
    with sigterm_as_interrupt():
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)   # the handler runs at the next bytecode
            for _ in range(1000):
                pass
    assert signal.getsignal(signal.SIGTERM) is old
