"""Child processes of the Reconstruction view, seen from the GUI thread.

``ProcessJob`` starts ``fn(*args, queue, stop_event, **kwargs)`` in a child process, polls its
message queue from a QTimer (never blocking the event loop) and re-emits each ``(kind, dict)``
message as a Qt signal. A child that dies without saying goodbye (a signal, a crash in native
code, the OOM killer) becomes one ``crashed`` signal with its exit code; the app keeps running.

Children come from a *forkserver* (Linux): a fresh interpreter started once, which has imported
torch and the pipeline (no Qt, no threads or locks of the app); each job is a fork of it, so a
run starts in a fraction of a second instead of re-importing torch. Elsewhere: spawn.

The server is started when the Reconstruction tab is built (``start_server``, a background
task): the first ``Process.start()`` waits until the server has imported ``PRELOAD`` (~2 s),
and that wait must not fall on the GUI thread when the first job starts.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import queue as _queue
import signal
import threading
from typing import Callable

from PySide6 import QtCore

POLL_MS = 40
PRELOAD = ("capture.gui.recon_child", "numpy", "torch", "scipy.spatial", "h5py", "recon.reconstruct",
           "recon.reconstruct.frames", "capture.gui.recon_jobs")
"""Imported once by the fork server, before any job (``recon_child`` first: it lowers the
server's priority)."""
_CTX = {"ctx": None}
_CTX_LOCK = threading.Lock()      # context() is called from the GUI thread and the server task
_SERVER = {"task": None, "stopping": False}
_SERVER_READY = threading.Event()
"""Set once the fork server has forked a child, i.e. its preload is over."""


def context():
    """The multiprocessing context of every job (one fork server per app)."""
    with _CTX_LOCK:
        if _CTX["ctx"] is None:
            if "forkserver" in mp.get_all_start_methods():
                ctx = mp.get_context("forkserver")
                ctx.set_forkserver_preload(list(PRELOAD))
            else:
                ctx = mp.get_context("spawn")
            _CTX["ctx"] = ctx
        return _CTX["ctx"]


def server_ready() -> bool:
    """True when jobs start without waiting for the fork server (its preload is over, or
    there is no fork server: spawn)."""
    return _SERVER_READY.is_set() or context().get_start_method() != "forkserver"


def start_server():
    """Start the fork server and wait for its preload in a background task (idempotent), so
    that no job's ``start()`` on the GUI thread waits for it. Returns the task, None when
    there is nothing to wait for (ready already, or spawn)."""
    if server_ready():
        return None
    task = _SERVER["task"]
    if task is not None and not task.finished.is_set():
        return task
    from .workers import run_in_background

    ctx = context()
    _SERVER["stopping"] = False

    def work(task) -> bool:
        from multiprocessing import forkserver

        from .recon_jobs import ready     # a module the server preloads, safe to import here

        try:
            forkserver.ensure_running()   # spawns the server; it starts its preload
            # The server forks only once its preload is over: this start() is the wait.
            p = ctx.Process(target=ready, name="recon-server-ready", daemon=True)
            p.start()
            p.join(10.0)
        except (EOFError, OSError):
            if _SERVER["stopping"]:       # the app is closing and ended the server
                return False
            raise
        _SERVER_READY.set()
        return True

    _SERVER["task"] = run_in_background(work, name="recon-fork-server")
    return _SERVER["task"]


def when_server_ready(fn: Callable[[], None]) -> None:
    """Call ``fn()`` on the GUI thread once jobs start without waiting (at once when they
    already do)."""
    task = start_server()
    if task is None:
        fn()
        return
    called = {"done": False}

    def once(*_) -> None:
        # not once the app has ended the server (closing); after a failure the job's own
        # start() tries again (and reports)
        if not called["done"] and not _SERVER["stopping"]:
            called["done"] = True
            fn()

    task.done.connect(once)
    task.failed.connect(once)
    if task.finished.is_set():     # it ended before the connections: its signal is gone
        QtCore.QTimer.singleShot(0, once)


def stop_server_start() -> None:
    """The app is closing: a fork server still busy with its preload is ended (nothing will be
    forked from it any more), so that the close does not wait for that preload. A ready server
    is left alone: it exits with the app."""
    task = _SERVER["task"]
    if task is None or task.finished.is_set() or _SERVER_READY.is_set():
        return
    from multiprocessing import forkserver

    pid = getattr(forkserver._forkserver, "_forkserver_pid", None)   # no public accessor
    if pid:
        _SERVER["stopping"] = True
        try:
            os.kill(pid, signal.SIGTERM)
        except OSError:
            pass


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

    def start_when_ready(self) -> "ProcessJob":
        """``start()`` once the fork server has preloaded (at once when it has, or without a
        fork server): ``Process.start()`` waits for that preload (~2 s, torch), which must not
        fall on the GUI thread. Until then the job is ``running`` (its stop event may be set
        already: the child then stops at once); not after ``shutdown()``. A start that fails
        is one ``crashed``."""
        def go() -> None:
            if self._done or self.process.pid is not None:
                return                    # shut down meanwhile (the app closed), or started
            try:
                self.start()
            except Exception as e:        # e.g. the fork server could not start
                from drivers.errors import first_line

                self._done = True
                self.timer.stop()
                self.crashed.emit(f"the {self.name} process could not start: {first_line(e)}")

        when_server_ready(go)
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
