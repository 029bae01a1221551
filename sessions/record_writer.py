"""The recording's file side: where the file may go, the write loop with its disk checks, and
how a recording ends (finalised, or abandoned as a crash leaves it).

Everything here runs on the recorder's single writer thread (``SessionWriter`` is used from one
thread only), except ``check_output``, which ``Recorder.start()`` calls before anything opens.
"""
from __future__ import annotations

import os
import queue
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from drivers.camera import DepthFrame
from drivers.errors import first_line

from . import format as F
from .record_meta import describe
from .record_streams import StreamState
from .record_types import RecorderConfig
from .writer import SessionWriter, free_bytes, is_disk_full, utc_iso

WRITE_BATCH_CAMERA = 16       # write at once when this many camera frames are buffered
WRITE_BATCH_GLOVE = 256
DISK_CHECK_INTERVAL_S = 0.25
DEFAULT_RESERVE_BYTES = 4_000_000   # + 2 s of data at the measured rate
DEFAULT_RESERVE_S = 2.0


def check_output(final_path: Path, partial_path: Path) -> None:
    """Refuse to start when the file or its ``.partial`` exists, or the folder cannot be made or
    written (FileExistsError / PermissionError / OSError, one line each)."""
    for p in (final_path, partial_path):
        if p.is_dir():
            raise IsADirectoryError(f"{p} is a directory; --out names the session file to "
                                    f"write (e.g. {p / 'session.h5'})")
        if p.exists() or p.is_symlink():
            what = "an interrupted recording (run 'capture validate --repair')" \
                if p == partial_path else "a file"
            raise FileExistsError(f"{p} already exists ({what}); choose another --out")
    parent = final_path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"cannot create directory {parent}: {e.strerror or e}") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PermissionError(f"cannot write to {parent}: permission denied")
    # Try it: some folders refuse new files whatever their permission bits say (/proc, /sys,
    # a read-only mount).
    try:
        fd = os.open(partial_path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        raise FileExistsError(f"{partial_path} already exists; choose another --out") from None
    except OSError as e:
        raise OSError(f"cannot create files in {parent}: {_create_reason(e)}") from None
    os.close(fd)
    os.unlink(partial_path)


def _create_reason(e: OSError) -> str:
    import errno

    if e.errno == errno.EROFS:
        return "read-only filesystem"
    if e.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    if e.errno == errno.ENOSPC:
        return "no space left on device"
    if e.errno in (errno.ENOENT, errno.EINVAL, errno.EOPNOTSUPP):
        return "this filesystem does not hold regular files (choose a folder on a disk)"
    return e.strerror or str(e)


def file_size(p: Path) -> int:
    try:
        return os.stat(p).st_size
    except OSError:
        return 0


class DiskGuard:
    """Free space against a reserve, every ``DISK_CHECK_INTERVAL_S``. reserve_bytes None: 4 MB +
    2 s of data at the file's measured growth rate (bytes/s, a decaying maximum)."""

    def __init__(self, path: Path, reserve_bytes: int | None) -> None:
        self.path = path
        self.reserve_bytes = reserve_bytes
        self._last = time.monotonic()
        self._last_size = 0
        self._rate_bps = 0.0

    def short(self, now: float) -> tuple[int, int] | None:
        """(free bytes, reserve) when less than the reserve is free, else None."""
        if now - self._last < DISK_CHECK_INTERVAL_S:
            return None
        size = file_size(self.path)
        self._rate_bps = max(0.8 * self._rate_bps,
                             (size - self._last_size) / max(now - self._last, 1e-3))
        self._last_size, self._last = size, now
        reserve = self.reserve_bytes
        if reserve is None:
            reserve = DEFAULT_RESERVE_BYTES + int(DEFAULT_RESERVE_S * self._rate_bps)
        room = free_bytes(self.path)
        return (room, reserve) if room < reserve else None


class WriteLoop:
    """Take queue items, batch them, write, flush at least every ``flush_interval_s``, stop on
    request / duration / all streams ended / disk short, then write what is left.

    on_stopping(): called once when stopping begins (the recorder stops and joins the pumps, so
    their last frames are in the queue). on_disk_short(msg): the recorder's error line.
    """

    def __init__(self, w: SessionWriter, q: queue.Queue, stop: threading.Event,
                 streams: dict[str, StreamState], cfg: RecorderConfig, t_end: float | None,
                 final_path: Path, on_stopping: Callable[[], None],
                 on_disk_short: Callable[[str], None]) -> None:
        self.w, self.q, self.stop, self.streams, self.cfg = w, q, stop, streams, cfg
        self.t_end = t_end
        self.final_path = final_path
        self.on_stopping = on_stopping
        self.on_disk_short = on_disk_short
        self.glove_buf: list = []
        self.cam_buf: list = []
        self.ev_buf: list = []
        self.cam_shape = None if w.camera_kind != "depth" else tuple(w.f[F.C_DEPTH].shape[1:])
        self._late_said = False

    def run(self, early: list) -> None:
        cfg = self.cfg
        disk = DiskGuard(self.w.path, cfg.disk_reserve_bytes)
        last_write = last_flush = time.monotonic()
        for item in early:
            self.take(item)
        stopping = False
        while True:
            if not stopping and (self.stop.is_set() or self._due() or self._all_ended()):
                stopping = True
                self.on_stopping()
            try:
                self.take(self.q.get(timeout=0.02))
                while True:           # drain what is there without waiting
                    try:
                        self.take(self.q.get_nowait())
                    except queue.Empty:
                        break
            except queue.Empty:
                if stopping:
                    break
            now = time.monotonic()
            if not stopping:
                short = disk.short(now)
                if short is not None:
                    room, reserve = short
                    self.ev_buf.append((time.monotonic_ns(), "disk_full",
                                        f"{room / 1e6:.1f} MB left (reserve {reserve / 1e6:.1f} MB): "
                                        f"stopping"))
                    self.on_disk_short(f"disk full: only {room / 1e6:.1f} MB left for "
                                       f"{self.final_path}; recording stopped and saved")
                    self.stop.set()
            if (now - last_write >= cfg.write_interval_s or len(self.cam_buf) >= WRITE_BATCH_CAMERA
                    or len(self.glove_buf) >= WRITE_BATCH_GLOVE):
                self.write_out()
                last_write = now
            if now - last_flush >= cfg.flush_interval_s:
                self.w.flush()
                last_flush = now
        self.write_out()

    def _due(self) -> bool:
        return self.t_end is not None and time.monotonic() >= self.t_end

    def _all_ended(self) -> bool:
        return all(st.ended for st in self.streams.values())

    def take(self, item) -> None:
        kind, obj = item
        if kind == "glove":
            self.glove_buf.append(obj)
        elif kind == "camera":
            w = self.w
            st = self.streams["camera"]
            if w.camera_kind is None:
                # The camera missed the first-frame timeout: the file has no camera datasets
                # (none can be added under SWMR). Say so once, count apart, keep the glove.
                st.not_recorded += 1
                if not self._late_said:
                    self._late_said = True
                    st.note = ("not recorded: first frame came after the "
                               f"{self.cfg.first_frame_timeout_s:g} s first-frame timeout")
                    self.ev_buf.append((time.monotonic_ns(), "error",
                                        f"camera: first frame (seq {obj.seq}) arrived after the "
                                        f"{self.cfg.first_frame_timeout_s:g} s first-frame "
                                        f"timeout; the camera is not recorded in this session "
                                        f"(its frames are counted as not_recorded, the glove "
                                        f"keeps recording)"))
            elif (w.camera_kind == "depth") != isinstance(obj, DepthFrame) or (
                    self.cam_shape is not None and obj.depth.shape[:2] != self.cam_shape):
                st.not_recorded += 1
                self.ev_buf.append((time.monotonic_ns(), "drop",
                                    f"camera: frame seq {obj.seq} has another kind/size; not "
                                    f"recorded"))
            else:
                self.cam_buf.append(obj)
        elif kind == "event":
            self.ev_buf.append(obj)

    def write_out(self) -> None:
        w = self.w
        if self.glove_buf:
            g = self.glove_buf
            w.append_glove(np.stack([x.raw for x in g]), [x.t_host_ns for x in g],
                           [x.seq for x in g],
                           t_receive_ns=[getattr(x, "t_receive_ns", None) for x in g])
            self.streams["glove"].wrote(len(g))
            g.clear()
        if self.cam_buf:
            c = self.cam_buf
            th = [x.t_host_ns for x in c]
            td = [x.t_device_ns for x in c]
            sq = [x.seq for x in c]
            if w.camera_kind == "depth":
                w.append_depth(np.stack([x.depth for x in c]), th, td, sq,
                               color=[getattr(x, "color", None) for x in c],
                               color_t_host_ns=[getattr(x, "color_t_host_ns", None) for x in c],
                               color_t_device_ns=[getattr(x, "color_t_device_ns", None)
                                                  for x in c])
            else:
                w.append_points([x.points for x in c], th, td, sq)
            self.streams["camera"].wrote(len(c))
            c.clear()
        if self.ev_buf:
            w.add_events(self.ev_buf)
            self.ev_buf.clear()


def finalise(w: SessionWriter, streams: dict[str, StreamState], t_start: float | None,
             final_path: Path) -> Path:
    """The stop event, the final summary, the clean-state flag and the rename to the final
    name. Returns the final path."""
    final = final_summary(streams, t_start)
    counts = final["frames"]
    w.add_events([(time.monotonic_ns(), "stop",
                   "recording stopped: " + ", ".join(f"{n} {c} frames" for n, c in counts.items()))])
    w.flush()
    devices = {n: describe(st.device) for n, st in streams.items()}
    return w.close(final=final, devices=devices, final_name=final_path)


def final_summary(streams: dict[str, StreamState], t_start: float | None) -> dict:
    """The ``final`` summary (docs/session-format.md): counts, losses per cause (each lost frame
    once; ``dropped`` is their sum), frames not recordable, failed streams, the glove decoder's
    counters. ``clean``: stopped on request/duration/end with every stream's thread alive."""
    elapsed = time.monotonic() - (t_start or time.monotonic())
    failed = {n: st.failed for n, st in streams.items() if st.failed}
    final = {"stop_utc": utc_iso(), "duration_s": elapsed,
             "frames": {n: st.written for n, st in streams.items()},
             "received": {n: st.received for n, st in streams.items()},
             "dropped": {n: st.dropped for n, st in streams.items()},
             "lost": {n: dict(st.lost) for n, st in streams.items()},
             "not_recorded": {n: st.not_recorded for n, st in streams.items()},
             "clean": not failed}
    if failed:
        final["failed"] = failed
    dec = {n: st.decoder_counters() for n, st in streams.items()}
    dec = {n: d for n, d in dec.items() if d}
    if dec:
        final["decoder"] = dec
    return final


def failure_message(w: SessionWriter | None, e: BaseException, partial_path: Path) -> str:
    """Record the failure in the file when there is one (best effort, then abandon it as a crash
    leaves it: ``capture validate --repair`` recovers the frames flushed before). Returns the
    one-line message for the user."""
    if w is not None and is_disk_full(e):
        msg = (f"disk full while writing {partial_path}: recording stopped; frames written "
               f"before are kept (run 'capture validate --repair {partial_path}')")
        _quiet(lambda: w.add_events([(time.monotonic_ns(), "disk_full", str(e)[:200])]))
        _quiet(w.flush)
    else:
        first = first_line(e)
        msg = f"{first}" if w is None else (f"recording stopped: {first}; frames written "
                                             f"before are kept in {partial_path}")
        if w is not None:
            _quiet(lambda: w.add_events([(time.monotonic_ns(), "error", first[:200])]))
            _quiet(w.flush)
    if w is not None:
        w.abort()
    return msg


def _quiet(fn) -> None:
    try:
        fn()
    except Exception:
        pass
