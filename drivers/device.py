"""The lifecycle every device object shares (glove, depth camera, replay drivers).

``open()`` / ``close()`` (and ``with``), ``start()``, a non-blocking ``latest()``, a blocking
``read(timeout)``, iteration over timestamped frames, ``counters`` and a static ``discover()``.
A producer thread (owned by the subclass) calls ``_publish(frame)``; consumers read from a
bounded queue whose overflow policy drops the oldest frame and counts it.

Every device is built from one config dataclass (``self.config``, validated in its
``__post_init__``; the recorder stores it in the session) and has a readable ``str()`` used in
messages (``glove(/dev/ttyUSB0)``, ``oak(1844301...)``, ``replay(path)``, ``synthetic(30 fps)``).
Lifecycle events (open, lost, reconnect, drop, end) go to the ``events`` deque (the recorder
copies it into the session's event log) and to the logger of the module that defines the device
class (``logging.getLogger(type(dev).__module__)``, e.g. ``drivers.glove``).
"""
from __future__ import annotations

import abc
import collections
import enum
import logging
import threading
import time
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Generic, Iterator, TypeVar

from .errors import DeviceError, DeviceLost, DeviceNotFound, EndOfStream  # noqa: F401  (re-exported from drivers.errors)

F = TypeVar("F")
C = TypeVar("C")

# Event kind -> log level. A loss is worth a warning even when a reconnect follows; the rest is
# the normal life of a device.
_EVENT_LEVELS = {"lost": logging.WARNING, "drop": logging.WARNING, "reconnect": logging.INFO,
                 "end": logging.INFO, "stall": logging.WARNING, "gap": logging.WARNING,
                 "error": logging.ERROR}
# Queue-overflow drops are counted per frame; the log gets one summary line per interval.
_DROP_LOG_INTERVAL_S = 1.0


def make_config(cls: type[C], config: C | None, overrides: dict) -> C:
    """``config`` with ``overrides`` applied (a new instance, validated again), or
    ``cls(**overrides)`` when no config is given. Unknown keys are a one-line TypeError."""
    known = {f.name for f in fields(cls)}
    bad = sorted(set(overrides) - known)
    if bad:
        raise TypeError(f"{cls.__name__} has no setting {', '.join(bad)}")
    if config is None:
        return cls(**overrides)
    if not isinstance(config, cls):
        raise TypeError(f"expected a {cls.__name__}, got {type(config).__name__}")
    return replace(config, **overrides) if overrides else config


class DeviceState(str, enum.Enum):
    CLOSED = "closed"
    OPEN = "open"              # opened, not streaming
    STREAMING = "streaming"
    RECONNECTING = "reconnecting"
    STALLED = "stalled"        # open and read, but no frame for the device's stall time
    LOST = "lost"              # unplugged / read error, no (more) reconnect
    FINISHED = "finished"      # a finite source (replay, dump) reached its end


@dataclass
class Counters:
    frames: int = 0        # frames delivered to the queue
    dropped: int = 0       # frames lost because the consumer fell behind (queue overflow)
    read_errors: int = 0
    reconnects: int = 0
    frames_disconnected: int = 0   # frames missed while the device was away (estimated)

    def to_dict(self) -> dict:
        return asdict(self)


def frames_missed(t_last_ns: int, t_next_ns: int, period_ns: float | None) -> int:
    """Frames a fixed-rate source sent, or would have sent, strictly between two frames stamped
    ``t_last_ns`` and ``t_next_ns`` (host ns), given its frame period: round(dt / P) - 1, never
    negative; 0 when the period is unknown. An estimate, for sources whose frames carry no
    counter that survives a reconnect (the glove's frames carry none at all)."""
    if not period_ns or period_ns <= 0 or t_next_ns <= t_last_ns:
        return 0
    return max(0, int(round((t_next_ns - t_last_ns) / period_ns)) - 1)


class StreamDevice(abc.ABC, Generic[F]):
    """Base class: frame queue, state, counters. Subclasses implement ``_open``, ``_close``,
    ``_run`` and ``__str__`` (abstract: a subclass missing one cannot be instantiated)."""

    kind = "device"
    config: Any = None

    def __init__(self, queue_size: int = 256) -> None:
        self._queue: collections.deque = collections.deque()
        self._queue_size = int(queue_size)
        self._cond = threading.Condition()
        self._latest: F | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self.state = DeviceState.CLOSED
        self.counters = self._make_counters()
        self.events: collections.deque = collections.deque(maxlen=1000)
        self._drops_logged = 0
        self._drop_log_t = 0.0

    # ---- subclass hooks ---------------------------------------------------------------------
    def _make_counters(self) -> Counters:
        return Counters()

    @abc.abstractmethod
    def _open(self) -> None:
        """Acquire the source (port, USB device, file); raise DeviceNotFound if it is absent."""

    @abc.abstractmethod
    def _close(self) -> None:
        """Release what ``_open`` acquired; must not raise for a half-open device."""

    @abc.abstractmethod
    def _run(self) -> None:
        """Producer loop; runs in the device thread until ``self._stop`` is set."""

    @abc.abstractmethod
    def __str__(self) -> str:
        """Short name for messages: ``kind(source)``, e.g. ``glove(/dev/ttyUSB0)``."""

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self} {self.state.value}>"

    @property
    def log(self) -> logging.Logger:
        """The logger of the module defining this device class."""
        return logging.getLogger(type(self).__module__)

    def describe(self) -> dict:
        """Identifiers and settings for session metadata."""
        return {"kind": self.kind}

    @staticmethod
    def discover() -> list[dict]:
        return []

    # ---- lifecycle ----------------------------------------------------------------------------
    def open(self) -> "StreamDevice[F]":
        if self.state is DeviceState.CLOSED:
            self._open()
            self.state = DeviceState.OPEN
            self.log.info("%s: open", self)
        return self

    def start(self) -> "StreamDevice[F]":
        if self.state is DeviceState.CLOSED:
            self.open()
        if self._thread is None:
            self._stop.clear()
            self.state = DeviceState.STREAMING
            self._thread = threading.Thread(target=self._thread_main, name=f"{self.kind}-reader",
                                            daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=5.0)
        self._thread = None
        with self._cond:
            self._cond.notify_all()

    def close(self) -> None:
        self.stop()
        if self.state is not DeviceState.CLOSED:
            try:
                self._close()
            finally:
                self.state = DeviceState.CLOSED
                self._log_drops(force=True)
                self.log.info("%s: closed (%s)", self,
                              ", ".join(f"{k} {v}" for k, v in self.counters.to_dict().items()))

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def _thread_main(self) -> None:
        try:
            self._run()
        except BaseException as e:   # surfaced to consumers through read()
            self._fail(e)
        finally:
            with self._cond:
                self._cond.notify_all()

    def _fail(self, exc: BaseException, state: DeviceState = DeviceState.LOST) -> None:
        self._error = exc
        self.state = state
        self.log_event("lost", str(exc))
        with self._cond:
            self._cond.notify_all()

    def _reconnect(self, connect, interval_s: float, name: str):
        """Retry ``connect()`` every ``interval_s`` seconds until it returns a handle (the device
        streams again; the handle is returned) or the device is stopped (None). A DeviceError
        from ``connect`` means "not back yet"."""
        self.state = DeviceState.RECONNECTING
        while not self._stop.is_set():
            try:
                handle = connect()
            except DeviceError as e:
                self.log.debug("%s: not back yet: %s", self, e)
                self._stop.wait(interval_s)
                continue
            if self._stop.is_set():   # stopped while reconnecting: do not leak the handle
                handle.close()
                return None
            self.counters.reconnects += 1
            self.state = DeviceState.STREAMING
            self.log_event("reconnect", f"{name} reconnected")
            return handle
        return None

    def log_event(self, kind: str, detail: str = "") -> None:
        """Record a lifecycle event: the ``events`` deque (copied into the session's event log)
        and this module's logger (one line)."""
        self.events.append((time.monotonic_ns(), kind, detail))
        level = _EVENT_LEVELS.get(kind, logging.INFO)
        if self.log.isEnabledFor(level):
            self.log.log(level, "%s: %s: %s", self, kind, " ".join(str(detail).split()))

    def _log_drops(self, force: bool = False) -> None:
        """One log line for the queue-overflow drops since the last one (rate-limited)."""
        n = self.counters.dropped - self._drops_logged
        if n <= 0:
            return
        now = time.monotonic()
        if force or now - self._drop_log_t >= _DROP_LOG_INTERVAL_S:
            self._drops_logged = self.counters.dropped
            self._drop_log_t = now
            self.log.warning("%s: drop: %d frame(s) dropped from the device queue (the consumer "
                             "fell behind; %d in all)", self, n, self.counters.dropped)

    # ---- producer side ------------------------------------------------------------------------
    def _publish(self, frame: F) -> None:
        with self._cond:
            if len(self._queue) >= self._queue_size:
                self._queue.popleft()
                self.counters.dropped += 1
                self._log_drops()
            self._queue.append(frame)
            self._latest = frame
            self.counters.frames += 1
            self._cond.notify_all()

    # ---- consumer side ------------------------------------------------------------------------
    def latest(self) -> F | None:
        """Most recent frame (does not consume the queue); None before the first frame."""
        return self._latest

    def read(self, timeout: float | None = 1.0) -> F:
        """Next frame from the queue. Raises DeviceLost / EndOfStream when the source is gone,
        TimeoutError when nothing arrived within ``timeout`` seconds (None waits forever)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._queue:
                if self.state is DeviceState.LOST:
                    raise DeviceLost(f"{self}: {self._error}")
                if self.state is DeviceState.FINISHED:
                    raise EndOfStream(f"{self}: end of stream")
                if self.state in (DeviceState.CLOSED, DeviceState.OPEN):
                    raise DeviceError(f"{self} is not streaming (call start())")
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    raise TimeoutError(f"{self}: no frame within {timeout:.1f} s")
                self._cond.wait(remaining if remaining is not None else 0.5)
            return self._queue.popleft()

    def read_available(self) -> list[F]:
        """All queued frames, without waiting."""
        with self._cond:
            out = list(self._queue)
            self._queue.clear()
            return out

    def __iter__(self) -> Iterator[F]:
        """Frames until the device is stopped, closed or finished (DeviceLost propagates)."""
        while True:
            try:
                yield self.read(timeout=0.5)
            except TimeoutError:
                if self._stop.is_set() or self.state is DeviceState.CLOSED:
                    return
            except EndOfStream:
                return
            except DeviceError:
                if self.state is DeviceState.LOST:
                    raise
                return

    @property
    def error(self) -> BaseException | None:
        return self._error

    def status(self) -> dict[str, Any]:
        return {"state": self.state.value, **self.counters.to_dict()}
