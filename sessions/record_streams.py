"""One pump per recorded device: read frames, account for drops, gaps and skew, queue them.

A pump blocks in ``device.read()``, stamps nothing (frames carry their own host times), counts
sequence gaps and the driver's own drops and checksum errors, copies the device's event log into
the session's, and puts ``(stream name, frame)`` on the writer's queue. A device that raises
``DeviceLost`` is brought back by ``record_reconnect`` while the other stream keeps recording.
"""
from __future__ import annotations

import collections
import queue
import threading
import time
from typing import Callable

import numpy as np

from drivers.device import DeviceError, DeviceState, EndOfStream

from . import format as F
from .record_reconnect import reopen_until_back
from .record_types import StreamStatus

EmitEvent = Callable[..., None]   # emit(kind, detail, t_ns=None)

POLL_INTERVAL_S = 0.5      # device counters and events are looked at twice a second
READ_TIMEOUT_S = 0.2       # a pump notices stop() within this


class StreamState:
    """Counters of one recorded stream, shared by its pump (received, dropped, gaps), the writer
    (written) and ``Recorder.status()`` (everything, read without locking)."""

    def __init__(self, name: str, device) -> None:
        self.name = name
        self.device = device
        self.received = 0
        self.written = 0
        self.dropped = 0
        self.gaps = 0
        self.pending = 0           # queued for the writer, not yet written
        self.times: collections.deque = collections.deque(maxlen=256)   # monotonic s of arrivals
        self.thread: threading.Thread | None = None
        self.ended = False
        self._lock = threading.Lock()

    def queued(self) -> None:
        with self._lock:
            self.pending += 1

    def wrote(self, n: int) -> None:
        self.written += n
        with self._lock:
            self.pending -= n

    def status(self, now: float) -> StreamStatus:
        """Snapshot; the rate is over the last 2 s of arrivals (``now``: time.monotonic())."""
        recent = [t for t in list(self.times) if t >= now - 2.0]
        rate = 0.0
        if len(recent) >= 2 and recent[-1] > recent[0]:
            rate = (len(recent) - 1) / (recent[-1] - recent[0])
        dev_state = getattr(getattr(self.device, "state", None), "value", "-")
        return StreamStatus(self.written, self.received, rate, self.dropped, self.gaps,
                            "ended" if self.ended else dev_state)


class SkewMeter:
    """Live skew between the camera and the glove (host clock, ns): each camera frame against
    the nearest glove frame, with ``time_offset_ns`` added to the glove times. Only for the
    status line; the file keeps the raw times."""

    def __init__(self, time_offset_ns: int = 0) -> None:
        self.time_offset_ns = int(time_offset_ns)
        self._glove_times: collections.deque = collections.deque(maxlen=64)
        self._prev_cam_t: int | None = None
        self.skew_ns: int | None = None
        self.max_skew_ns: int | None = None

    def glove_frame(self, t_host_ns: int) -> None:
        self._glove_times.append(t_host_ns)

    def camera_frame(self, t_host_ns: int) -> None:
        # The skew of the *previous* camera frame: by now the glove frames around it (before and
        # after) have arrived.
        if self._glove_times and self._prev_cam_t is not None:
            d = np.asarray(self._glove_times) + self.time_offset_ns - self._prev_cam_t
            sk = int(d[np.argmin(np.abs(d))])
            self.skew_ns = sk
            if self.max_skew_ns is None or abs(sk) > abs(self.max_skew_ns):
                self.max_skew_ns = abs(sk)
        self._prev_cam_t = t_host_ns


class Pump:
    """The read loop of one stream (run it in its own thread: ``Pump(...).run``).

    stop: set by the recorder to end the loop. emit: the recorder's event sink. out: the
    writer's queue. max_pending: frames queued for the writer before this stream drops (one
    ``drop`` event per poll, not one per frame). reconnect_interval_s: retry period for a lost
    device that does not reconnect itself.
    """

    def __init__(self, st: StreamState, *, stop: threading.Event, emit: EmitEvent,
                 out: queue.Queue, max_pending: int, skew: SkewMeter,
                 reconnect_interval_s: float) -> None:
        self.st = st
        self.stop = stop
        self.emit = emit
        self.out = out
        self.max_pending = max_pending
        self.skew = skew
        self.reconnect_interval_s = reconnect_interval_s
        dev = st.device
        self._last_dropped = dev.counters.dropped
        self._last_crc = getattr(dev.counters, "checksum_errors", 0)
        self._last_seq: int | None = None
        self._behind = 0
        # Events the device logged before the recording are not the session's.
        self._last_ev_t = max((e[0] for e in list(dev.events)), default=0)

    def run(self) -> None:
        st, dev = self.st, self.st.device
        next_poll = 0.0
        while not self.stop.is_set():
            try:
                fr = dev.read(timeout=READ_TIMEOUT_S)
            except TimeoutError:
                fr = None
            except EndOfStream:
                self._end()
                return
            except DeviceError as e:
                if self.stop.is_set():
                    return
                self.emit("lost", f"{st.name} lost: {e}")
                reopen_until_back(dev, st.name, self.stop, self.reconnect_interval_s, self.emit)
                self._last_dropped = dev.counters.dropped
                continue
            now = time.monotonic()
            if fr is not None:
                self._take(fr, now)
            if now >= next_poll:
                next_poll = now + POLL_INTERVAL_S
                self._poll_device()
                if getattr(dev, "state", None) is DeviceState.FINISHED and fr is None:
                    self._end()
                    return
        # Stopped: what the device counted or logged since the last poll (a reconnect just
        # before the stop, the last drops) still belongs to this recording.
        self._poll_device()

    def _end(self) -> None:
        self.st.ended = True
        self.emit("end", f"{self.st.name}: end of stream")

    def _take(self, fr, now: float) -> None:
        st = self.st
        st.received += 1
        st.times.append(now)
        last = self._last_seq
        if last is not None and fr.seq > last + 1:
            n = fr.seq - last - 1
            st.dropped += n
            st.gaps += 1
            self.emit("gap", f"{st.name}: {n} frames missing (seq {last} -> {fr.seq})")
        self._last_seq = fr.seq
        if st.name == "glove":
            self.skew.glove_frame(fr.t_host_ns)
            if st.received == 1:
                bo = getattr(st.device, "byte_order", None)
                self.emit("note", f"glove: first frame, firmware byte order {bo or '-'}")
        else:
            self.skew.camera_frame(fr.t_host_ns)
        if st.pending >= self.max_pending:
            st.dropped += 1
            self._behind += 1
        else:
            st.queued()
            self.out.put((st.name, fr))

    def _poll_device(self) -> None:
        """The recorder's own overflow, the driver's drop and checksum counters, and the
        device's new events, as session events."""
        st, dev = self.st, self.st.device
        if self._behind:
            self.emit("drop", f"{st.name}: {self._behind} frames dropped (writer behind)")
            self._behind = 0
        d = dev.counters.dropped
        if d > self._last_dropped:
            st.dropped += d - self._last_dropped
            self.emit("drop", f"{st.name}: {d - self._last_dropped} frames dropped in the "
                              f"driver queue")
            self._last_dropped = d
        crc = getattr(dev.counters, "checksum_errors", 0)
        if crc > self._last_crc:
            self.emit("drop", f"{st.name}: {crc - self._last_crc} corrupted frames discarded "
                              f"(checksum)")
            st.dropped += crc - self._last_crc
            self._last_crc = crc
        for t, kind, detail in list(dev.events):
            if t > self._last_ev_t:
                self._last_ev_t = t
                k = kind if kind in F.EVENT_KINDS else "note"
                self.emit(k, f"{st.name}: {detail}", t_ns=t)
