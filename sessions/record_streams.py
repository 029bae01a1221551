"""One pump per recorded device: read frames, account for drops, gaps and skew, queue them.

A pump blocks in ``device.read()``, stamps nothing (frames carry their own host times), counts
lost frames, copies the device's event log into the session's, and puts ``(stream name, frame)``
on the writer's queue. A device that raises ``DeviceLost`` is brought back by
``record_reconnect`` while the other stream keeps recording.

Every lost frame is counted once, under one cause (``LOSS_CAUSES``):

- ``queue_overflow``: the driver's own queue overflowed (``device.counters.dropped``);
- ``lost_on_wire``: glove frames the decoder inferred lost from skipped bytes
  (``counters.frames_lost``, corrupted frames included; drivers without it: frames discarded for
  a bad checksum). They take no sequence number;
- ``sequence_gap``: a jump in the frames' sequence numbers that the two above do not explain
  (frames the device itself lost). A queue overflow also shows as a jump (the dropped frames had
  numbers): the jump consumes those drops instead of being counted again;
- ``writer_backlog``: the recorder's queue to the writer was full;
- ``disconnected``: frames missed while a device was unplugged, from the last frame before the
  loss to the first after the reconnect (``counters.frames_disconnected``: the driver's estimate
  from the time between them and the frame period; neither the glove's frames nor the camera's
  restarted numbering can say it exactly). A stall (the device sent nothing) is not a loss;
- ``unrecordable``: the frame cannot go into the file (the camera missed the first-frame
  timeout, so the file has no camera datasets; a frame of another kind or size). Not a loss of
  the device: counted apart (``not_recorded``), never in ``dropped``.
"""
from __future__ import annotations

import collections
import queue
import threading
import time
from typing import Callable

import numpy as np

from drivers.device import DeviceError, DeviceState, EndOfStream
from drivers.errors import first_line

from . import format as F
from .record_reconnect import reopen_until_back
from .record_types import StreamStatus

EmitEvent = Callable[..., None]   # emit(kind, detail, t_ns=None)

POLL_INTERVAL_S = 0.5      # device counters and events are looked at twice a second
LOSS_CAUSES = ("queue_overflow", "sequence_gap", "lost_on_wire", "writer_backlog", "disconnected")
DECODER_COUNTERS = ("bytes_read", "bytes_skipped", "checksum_errors", "resyncs", "frames_lost")
READ_TIMEOUT_S = 0.2       # a pump notices stop() within this


class StreamState:
    """Counters of one recorded stream, shared by its pump (received, dropped, gaps), the writer
    (written) and ``Recorder.status()`` (everything, read without locking)."""

    def __init__(self, name: str, device) -> None:
        self.name = name
        self.device = device
        self.received = 0
        self.written = 0
        self.lost = dict.fromkeys(LOSS_CAUSES, 0)   # frames lost, per cause (module docstring)
        self.not_recorded = 0      # frames received that the file cannot hold ("unrecordable")
        self.gaps = 0
        self.failed: str | None = None    # the pump died of an unexpected error (its message)
        self.note: str | None = None      # shown in the status (e.g. camera not recorded)
        self.decoder: dict = {}           # the driver's decoder counters, summed since the start
        self.pending = 0           # queued for the writer, not yet written
        self.times: collections.deque = collections.deque(maxlen=256)   # monotonic s of arrivals
        self.thread: threading.Thread | None = None
        self.ended = False
        self._lock = threading.Lock()

    @property
    def dropped(self) -> int:
        """Frames lost, all causes (each lost frame once)."""
        return sum(self.lost.values())

    def lose(self, cause: str, n: int) -> None:
        self.lost[cause] += int(n)

    def decoder_counters(self) -> dict:
        """The driver's decoder counters since the recording started (``DECODER_COUNTERS`` the
        device has; {} for a device without them), summed across decoder restarts."""
        return dict(self.decoder)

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
        state = "failed" if self.failed else ("ended" if self.ended else dev_state)
        return StreamStatus(self.written, self.received, rate, self.dropped, self.gaps,
                            state, dict(self.lost), self.not_recorded, self.failed or self.note)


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
        self._has_wire = isinstance(getattr(dev.counters, "frames_lost", None), (int, np.integer))
        self._last_wire = getattr(dev.counters, "frames_lost", 0) if self._has_wire else 0
        self._last_disc = int(getattr(dev.counters, "frames_disconnected", 0))
        self._dec_last = {k: int(getattr(dev.counters, k)) for k in DECODER_COUNTERS
                          if isinstance(getattr(dev.counters, k, None), (int, np.integer))}
        st.decoder = dict.fromkeys(self._dec_last, 0)
        self._last_seq: int | None = None
        self._behind = 0
        self._queue_new = 0        # queue overflows not yet reported as an event
        self._unexplained = 0      # counted losses not yet matched by a sequence jump
        # Events the device logged before the recording are not the session's.
        self._last_ev_t = max((e[0] for e in list(dev.events)), default=0)

    def run(self) -> None:
        """The loop; an unexpected exception marks the stream failed (``StreamState.failed``,
        an ``error`` event) and ends it instead of vanishing with the thread."""
        try:
            self._loop()
        except BaseException as e:
            msg = f"{self.st.name}: recording thread failed: {type(e).__name__}: {first_line(e)}"
            self.st.failed = msg
            self.st.ended = True
            try:
                self.emit("error", msg)
            except Exception:
                pass

    def _loop(self) -> None:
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
                self._count_driver(dev)        # what it counted before the loss
                self._last_dropped = dev.counters.dropped
                self._unexplained = 0          # numbering may restart: nothing to match
                self._last_seq = None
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
        self._poll_device()       # what the device counted or logged last is this recording's
        self.st.ended = True
        self.emit("end", f"{self.st.name}: end of stream")

    def _take(self, fr, now: float) -> None:
        st = self.st
        st.received += 1
        st.times.append(now)
        last = self._last_seq
        if last is not None and fr.seq > last + 1:
            n = fr.seq - last - 1
            # The driver counts a drop before the frame after it can be read: the counters now
            # include every overflow this jump can stand for.
            self._count_driver(st.device)
            explained = min(n, self._unexplained)
            self._unexplained -= explained
            rest = n - explained
            if rest:
                st.lose("sequence_gap", rest)
                st.gaps += 1
                self.emit("gap", f"{st.name}: {rest} frames missing (seq {last} -> {fr.seq})"
                          + (f"; {explained} more dropped in the driver queue" if explained
                             else ""))
        elif last is not None and fr.seq <= last:
            self._unexplained = 0              # numbering restarted (a re-opened device)
        self._last_seq = fr.seq
        if st.name == "glove":
            self.skew.glove_frame(fr.t_host_ns)
            if st.received == 1:
                bo = getattr(st.device, "byte_order", None)
                self.emit("note", f"glove: first frame, firmware byte order {bo or '-'}")
        else:
            self.skew.camera_frame(fr.t_host_ns)
        if st.pending >= self.max_pending:
            st.lose("writer_backlog", 1)
            self._behind += 1
        else:
            st.queued()
            self.out.put((st.name, fr))

    def _count_driver(self, dev) -> None:
        """Take the driver's new queue overflows and wire losses into the counts (once each),
        and its decoder counters into ``st.decoder`` (a counter that went down restarted)."""
        st = self.st
        for k, last in self._dec_last.items():
            v = int(getattr(dev.counters, k, 0))
            st.decoder[k] += v - last if v >= last else v
            self._dec_last[k] = v
        d = dev.counters.dropped
        if d > self._last_dropped:
            n = d - self._last_dropped
            st.lose("queue_overflow", n)
            self._queue_new += n
            self._unexplained += n
        self._last_dropped = d
        if self._has_wire:
            w = int(dev.counters.frames_lost)
            if w > self._last_wire:    # the device logs its own "gap" event for these
                # (frames lost on the wire take no sequence number: no jump to match)
                st.lose("lost_on_wire", w - self._last_wire)
            self._last_wire = w
        else:
            crc = getattr(dev.counters, "checksum_errors", 0)
            if crc > self._last_crc:
                self.emit("drop", f"{st.name}: {crc - self._last_crc} corrupted frames "
                                  f"discarded (checksum)")
                st.lose("lost_on_wire", crc - self._last_crc)
            self._last_crc = crc
        disc = int(getattr(dev.counters, "frames_disconnected", 0))
        if disc > self._last_disc:
            st.lose("disconnected", disc - self._last_disc)
            st.gaps += 1
            self.emit("gap", f"{st.name}: ~{disc - self._last_disc} frames missed while "
                             f"disconnected (estimated from the frame period)")
        self._last_disc = disc

    def _poll_device(self) -> None:
        """The recorder's own overflow, the driver's drop and loss counters, and the device's
        new events, as session events."""
        st, dev = self.st, self.st.device
        if self._behind:
            self.emit("drop", f"{st.name}: {self._behind} frames dropped (writer behind)")
            self._behind = 0
        self._count_driver(dev)
        if self._queue_new:
            self.emit("drop", f"{st.name}: {self._queue_new} frames dropped in the driver queue")
            self._queue_new = 0
        for t, kind, detail in list(dev.events):
            if t > self._last_ev_t:
                self._last_ev_t = t
                k = kind if kind in F.EVENT_KINDS else "note"
                if k in ("drop", "gap") and not (k == "gap" and self._has_wire):
                    # The pump reports queue overflows and sequence jumps itself, once; the
                    # device's own line about them is kept as a note. (A glove decoder's "gap"
                    # events are the only report of frames lost on the wire: kept as they are.)
                    k = "note"
                detail = str(detail)
                if not detail.startswith(f"{st.name}"):     # "glove: ..." already names it
                    detail = f"{st.name}: {detail}"
                self.emit(k, detail, t_ns=t)
