"""Threads and timers of the app.

Rules the GUI keeps so that it stays responsive at full device rates:

- Blocking work (opening a device, starting/stopping the recorder, tare, time-offset estimate,
  opening a session) runs in a ``BackgroundTask`` (a Python thread); its result comes back to
  the GUI thread through a queued Qt signal.
- Views never redraw per incoming frame. One ``RefreshClock`` (a QTimer, 30-60 Hz) asks the
  current ``FrameSource`` for a ``ViewFrame`` snapshot (the *latest* glove and camera frames,
  or the frames at the playback position) and hands it to the views, which skip work when the
  frame's sequence number has not changed.
"""
from __future__ import annotations

import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from PySide6 import QtCore
from drivers.errors import first_line


class _TaskSignals(QtCore.QObject):
    done = QtCore.Signal(object)
    failed = QtCore.Signal(str)
    progress = QtCore.Signal(float)


class BackgroundTask:
    """Runs ``fn(task)`` in a daemon thread; ``done(result)`` / ``failed(message)`` arrive in the
    GUI thread. ``fn`` may call ``task.report(fraction)`` for a progress bar and should poll
    ``task.cancelled``. Error messages are one line (the exception's first line)."""

    _live: set["BackgroundTask"] = set()   # keep tasks (and their signal objects) alive

    def __init__(self, fn: Callable[["BackgroundTask"], Any], name: str = "gui-task") -> None:
        self.fn = fn
        self.name = name
        self.signals = _TaskSignals()
        self.done = self.signals.done
        self.failed = self.signals.failed
        self.progress = self.signals.progress
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)
        self.finished = threading.Event()
        self.detached = threading.Event()   # set when the app closes: the result is dropped
        self.on_dropped: Callable[[Any], None] | None = None   # gets a dropped result (close it)

    def start(self) -> "BackgroundTask":
        BackgroundTask._live.add(self)
        # Drop the reference in the GUI thread once the (queued) result was delivered.
        self.signals.done.connect(self._forget)
        self.signals.failed.connect(self._forget)
        self._thread.start()
        return self

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def report(self, fraction: float) -> None:
        try:
            if not self.detached.is_set():
                self.signals.progress.emit(float(fraction))
        except RuntimeError:   # the app is gone
            pass

    def wait(self, timeout: float | None = None) -> bool:
        return self.finished.wait(timeout)

    def _main(self) -> None:
        try:
            result = self.fn(self)
        except BaseException as e:  # every failure becomes one line for a message box
            msg = first_line(e)
            if not isinstance(e, (OSError, ValueError, LookupError, TimeoutError, RuntimeError)):
                msg = f"{type(e).__name__}: {msg}"
                if not self.detached.is_set():
                    traceback.print_exc()
            self._deliver(self.signals.failed, msg)
        else:
            self._deliver(self.signals.done, result)

    def _deliver(self, signal, value) -> None:
        """Emit the result, unless the app is closing (its receivers are being destroyed):
        a late completion is then dropped silently (``on_dropped`` gets a dropped result)."""
        try:
            if not self.detached.is_set():
                try:
                    signal.emit(value)
                    return
                except RuntimeError:   # "Signal source has been deleted": the app is gone
                    pass
            if signal is self.signals.done and self.on_dropped is not None:
                try:
                    self.on_dropped(value)
                except Exception:
                    pass
        finally:
            self.finished.set()

    def _forget(self, *_):
        BackgroundTask._live.discard(self)


CLOSE_TASKS_WAIT_S = 15.0
"""Longest wait at close for background tasks still running (the reconstruction warm-up's
torch import among them): a thread still importing while Python exits can crash it."""


def shutdown_tasks(timeout: float = CLOSE_TASKS_WAIT_S) -> bool:
    """The app is closing: drop every pending task's result (no signal reaches the destroyed
    window), ask them to cancel and wait up to ``timeout`` seconds in all for their threads,
    so none runs on (e.g. in the middle of importing torch) while the interpreter shuts down.
    True when every task has ended."""
    tasks = list(BackgroundTask._live)
    for t in tasks:
        t.detached.set()
        t.cancel()
    deadline = time.monotonic() + max(0.0, timeout)
    ok = True
    for t in tasks:
        if t._thread.ident is None:
            continue
        t._thread.join(max(0.0, deadline - time.monotonic()))
        if t._thread.is_alive():
            ok = False
        else:
            BackgroundTask._live.discard(t)
    return ok


def run_in_background(fn: Callable[[BackgroundTask], Any], on_done: Callable[[Any], None] | None = None,
                      on_failed: Callable[[str], None] | None = None,
                      on_progress: Callable[[float], None] | None = None,
                      name: str = "gui-task") -> BackgroundTask:
    task = BackgroundTask(fn, name)
    if on_done is not None:
        task.done.connect(on_done)
    if on_failed is not None:
        task.failed.connect(on_failed)
    if on_progress is not None:
        task.progress.connect(on_progress)
    return task.start()


# ---- what the views draw ---------------------------------------------------------------------
@dataclass
class ViewFrame:
    """One snapshot for the views.

    raw: (24, 48) uint16 glove counts or None; glove_key changes whenever ``raw`` is a different
    frame (a sequence number live, a frame index in playback). camera: a drivers.camera
    DepthFrame / PointFrame or None, camera_key likewise. t_s: time of the snapshot in seconds
    (host clock live, session time in playback), used by the total-force plot.
    meshes: optional reconstruction results to draw, {"hand": (V, F), "object": (V, F)}, metres,
    camera frame.
    """

    raw: np.ndarray | None = None
    glove_key: Any = None
    camera: Any = None
    camera_key: Any = None
    t_s: float = 0.0
    meshes: dict | None = None
    label: str = "live"
    extra: dict = field(default_factory=dict)


class FrameSource:
    """Something the refresh clock can pull a ViewFrame from."""

    def snapshot(self) -> ViewFrame:  # pragma: no cover - interface
        raise NotImplementedError


class LiveSource(FrameSource):
    """The latest frames of the connected devices (``latest()`` never consumes a device queue,
    so a recorder reading the same devices loses nothing)."""

    def __init__(self, hub) -> None:
        self.hub = hub

    def snapshot(self) -> ViewFrame:
        vf = ViewFrame(t_s=time.monotonic(), label="live")
        g = self.hub.glove
        if g is not None:
            fr = g.latest()
            if fr is not None:
                vf.raw, vf.glove_key = fr.raw, ("live", id(g), fr.seq)
                vf.t_s = fr.t_host_ns * 1e-9
        c = self.hub.camera
        if c is not None:
            fr = c.latest()
            if fr is not None:
                vf.camera, vf.camera_key = fr, ("live", id(c), fr.seq)
        return vf


class RefreshClock(QtCore.QObject):
    """Calls ``callback()`` at ``rate_hz`` from the GUI thread and measures how long each call
    took and how often it really ran (for the status bar and benchmarks/bench_gui.py)."""

    def __init__(self, callback: Callable[[], None], rate_hz: float = 30.0, parent=None) -> None:
        super().__init__(parent)
        self.callback = callback
        self.timer = QtCore.QTimer(self)
        self.timer.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
        self.timer.timeout.connect(self._tick)
        self.set_rate(rate_hz)
        self.durations_s: deque[float] = deque(maxlen=600)
        self.ticks: deque[float] = deque(maxlen=600)

    def set_rate(self, rate_hz: float) -> None:
        self.rate_hz = float(rate_hz)
        self.timer.setInterval(max(1, int(round(1000.0 / self.rate_hz))))

    def start(self) -> None:
        self.timer.start()

    def stop(self) -> None:
        self.timer.stop()

    def _tick(self) -> None:
        t0 = time.perf_counter()
        try:
            self.callback()
        finally:
            t1 = time.perf_counter()
            self.durations_s.append(t1 - t0)
            self.ticks.append(t1)

    def achieved_hz(self, window_s: float = 2.0) -> float:
        """Refreshes per second over the last ``window_s`` seconds."""
        if len(self.ticks) < 2:
            return 0.0
        now = self.ticks[-1]
        recent = [t for t in self.ticks if now - t <= window_s]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)

    def stats(self) -> dict:
        d = np.asarray(self.durations_s, dtype=float) * 1e3
        if not len(d):
            return {"refresh_hz": 0.0, "frame_ms_mean": 0.0, "frame_ms_p95": 0.0, "frame_ms_max": 0.0}
        return {"refresh_hz": self.achieved_hz(), "frame_ms_mean": float(d.mean()),
                "frame_ms_p95": float(np.percentile(d, 95)), "frame_ms_max": float(d.max())}
