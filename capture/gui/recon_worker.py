"""Child processes of the Reconstruction view, seen from the GUI thread.

``ProcessJob`` starts ``fn(*args, queue, stop_event, **kwargs)`` in a child process, polls its
message queue from a QTimer (never blocking the event loop) and re-emits each ``(kind, dict)``
message as a Qt signal. A child that dies without saying goodbye (a signal, a crash in native
code, the OOM killer) becomes one ``crashed`` signal with its exit code; the app keeps running.

Children come from a *forkserver* (Linux): a fresh interpreter started once, which has imported
torch and the pipeline (no Qt, no threads or locks of the app); each job is a fork of it, so a
run starts in a fraction of a second instead of re-importing torch. Elsewhere: spawn.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import queue as _queue
from typing import Callable

from PySide6 import QtCore

POLL_MS = 40
PRELOAD = ("capture.gui.recon_child", "numpy", "torch", "scipy.spatial", "h5py", "recon.reconstruct",
           "recon.reconstruct.frames", "capture.gui.recon_jobs")
"""Imported once by the fork server, before any job (``recon_child`` first: it lowers the
server's priority)."""
_CTX = {"ctx": None}


def context():
    """The multiprocessing context of every job (one fork server per app)."""
    if _CTX["ctx"] is None:
        if "forkserver" in mp.get_all_start_methods():
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload(list(PRELOAD))
        else:
            ctx = mp.get_context("spawn")
        _CTX["ctx"] = ctx
    return _CTX["ctx"]
FAREWELLS = ("finished", "stopped")
"""Messages a child sends last on a normal exit."""


class ProcessJob(QtCore.QObject):
    """One child process. Signals: ``message(kind, payload)``, ``ended(exitcode)`` after a
    farewell message and a normal exit, ``crashed(text)`` otherwise."""

    message = QtCore.Signal(str, object)
    ended = QtCore.Signal(int)
    crashed = QtCore.Signal(str)

    def __init__(self, fn: Callable, args: tuple = (), kwargs: dict | None = None,
                 name: str = "recon-job", parent=None) -> None:
        super().__init__(parent)
        self.ctx = context()
        self.queue = self.ctx.Queue()
        self.stop_event = self.ctx.Event()
        kwargs = dict(kwargs or {})
        kwargs.setdefault("app_nice", os.nice(0))   # children nice themselves relative to the app
        self.process = self.ctx.Process(target=fn, args=(*args, self.queue, self.stop_event),
                                        kwargs=kwargs, name=name, daemon=True)
        self.name = name
        self.said_goodbye = False
        self._done = False
        self.timer = QtCore.QTimer(self)
        self.timer.setInterval(POLL_MS)
        self.timer.timeout.connect(self.poll)

    def start(self) -> "ProcessJob":
        self.process.start()
        self.timer.start()
        return self

    @property
    def pid(self) -> int | None:
        return self.process.pid

    @property
    def running(self) -> bool:
        return not self._done

    def stop(self) -> None:
        """Ask the child to stop cleanly (batch: after the current frame, file resumable)."""
        self.stop_event.set()

    def kill(self) -> None:
        """End the child at once (SIGKILL): what a crash looks like, for the app."""
        if self.process.is_alive():
            self.process.kill()

    def poll(self, max_messages: int = 200) -> None:
        """Deliver queued messages; notice the child's end."""
        for _ in range(max_messages):
            try:
                kind, payload = self.queue.get_nowait()
            except _queue.Empty:
                break
            except (EOFError, OSError):   # the child died while writing a message
                break
            if kind in FAREWELLS:
                self.said_goodbye = True
            self.message.emit(kind, payload)
        if not self._done and not self.process.is_alive():
            # Drain what the child put before it exited (the feeder thread flushes on exit).
            try:
                while True:
                    kind, payload = self.queue.get(timeout=0.05)
                    if kind in FAREWELLS:
                        self.said_goodbye = True
                    self.message.emit(kind, payload)
            except (_queue.Empty, EOFError, OSError):
                pass
            self._done = True
            self.timer.stop()
            code = self.process.exitcode
            if self.said_goodbye and code == 0:
                self.ended.emit(0)
            else:
                how = (f"was killed by signal {-code}" if code is not None and code < 0
                       else f"exited with code {code}")
                self.crashed.emit(f"the {self.name} process {how}")

    def wait(self, timeout: float | None = None) -> bool:
        """Join the child (tests, shutdown); True when it has ended."""
        self.process.join(timeout)
        return not self.process.is_alive()

    def shutdown(self, timeout: float = 5.0) -> None:
        """Stop the child, wait up to ``timeout`` s, then kill it (the app is closing).

        The queue is drained (messages discarded) while waiting: a child whose unread messages
        fill the pipe blocks in its queue's feeder thread at exit and would never end."""
        import time

        self.timer.stop()
        self.stop()
        deadline = time.monotonic() + timeout
        while self.process.is_alive() and time.monotonic() < deadline:
            self._discard_queued()
            self.process.join(0.02)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(2.0)
        self._discard_queued()
        self._done = True

    def _discard_queued(self, max_messages: int = 1000) -> None:
        for _ in range(max_messages):
            try:
                self.queue.get_nowait()
            except (_queue.Empty, EOFError, OSError, ValueError):
                return
            except Exception:   # a message that cannot be unpickled any more
                continue
