"""Recorder: glove and camera threads -> one queue -> the single writer thread -> session file.

Threads:
- one *pump* per device: blocks in ``device.read()``, stamps nothing (frames carry their own host
  times), counts drops and sequence gaps, copies device events, and puts frames on the queue.
  A device that is lost is retried every ``reconnect_interval_s`` while the other keeps
  recording; the gap is recorded as events.
- one *writer* (``SessionWriter`` owner): creates the file once the camera's first frame tells
  its kind and size, batches frames, compresses, flushes at least every ``flush_interval_s``,
  and finalises (state flag, summary, rename ``.partial`` -> final) on stop.

``status()`` is a cheap snapshot for a live line or a GUI and never blocks; ``start()``,
``marker()`` and ``stop(wait=False)`` never block either.
"""
from __future__ import annotations

import collections
import os
import queue
import threading
import time
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import first_line

from . import format as F
from .writer import SessionWriter, WriterConfig, free_bytes, is_disk_full


@dataclass
class RecorderConfig:
    """Recorder settings (stored in the session's config attribute)."""

    flush_interval_s: float = 0.25     # <= 1 s: at most this (+ one write batch) is lost in a crash
    write_interval_s: float = 0.1      # batch frames this long before writing
    first_frame_timeout_s: float = 5.0  # wait this long for the camera's first frame
    reconnect_interval_s: float = 1.0
    max_pending_camera: int = 256      # camera frames queued for the writer before dropping
    max_pending_glove: int = 20000
    time_offset_ns: int = 0            # used only for the live skew figure
    duration_s: float | None = None    # stop by itself after this long (None: until stop())
    disk_reserve_bytes: int | None = None   # stop cleanly when less is free; None: 4 MB + 2 s of data
    writer: WriterConfig = field(default_factory=WriterConfig)


@dataclass
class StreamStatus:
    frames: int = 0            # frames written to the file
    received: int = 0          # frames received from the device
    rate_hz: float = 0.0
    dropped: int = 0           # driver queue overflows + recorder overflows + seq gaps
    gaps: int = 0              # gap events (sequence jumps)
    state: str = "-"


@dataclass
class RecorderStatus:
    state: str                         # idle | starting | recording | stopping | stopped | failed
    path: str                          # file being written (``.partial`` while recording)
    final_path: str
    elapsed_s: float
    file_bytes: int
    streams: dict[str, StreamStatus]
    skew_ms: float | None              # latest camera frame vs nearest glove frame
    max_skew_ms: float | None
    events: int
    error: str | None

    def as_dict(self) -> dict:
        return asdict(self)

    def line(self) -> str:
        """One human line: elapsed, per-stream rate/frames/drops, skew, size."""
        m, s = divmod(int(self.elapsed_s), 60)
        parts = [f"{self.state} {m:02d}:{s:02d}"]
        for name, st in self.streams.items():
            unit = "Hz" if name == "glove" else "fps"
            parts.append(f"{name} {st.rate_hz:5.1f} {unit} {st.frames} fr {st.dropped} drop"
                         + ("" if st.state in ("streaming", "-") else f" [{st.state}]"))
        if self.skew_ms is not None:
            parts.append(f"skew {self.skew_ms:+.1f} ms")
        parts.append(f"{self.file_bytes / 1e6:.1f} MB")
        if self.error:
            parts.append(f"ERROR: {self.error}")
        return " | ".join(parts)


class _Stream:
    def __init__(self, name: str, device) -> None:
        self.name = name
        self.device = device
        self.received = 0
        self.written = 0
        self.dropped = 0
        self.gaps = 0
        self.pending = 0
        self.times: collections.deque = collections.deque(maxlen=256)
        self.thread: threading.Thread | None = None
        self.ended = False


def _asdict(x):
    if x is None:
        return None
    if is_dataclass(x):
        return asdict(x)
    return dict(x) if isinstance(x, dict) else repr(x)


class Recorder:
    """Record a glove and/or a camera (StreamDevice objects) into one session file.

    out: final file name (``.h5``); the file is written as ``out + '.partial'`` and renamed on a
    clean stop. metadata: subject/object/task/notes (any JSON). calibration: the glove
    calibration to snapshot (default: the built-in table; its ``drift`` settings make readers
    drift-correct the forces). extrinsics: camera -> world calibration to snapshot (a
    calib.files.Extrinsics, its JSON document or a file path; checked here), with
    ``extrinsics_source`` saying where it came from.
    """

    def __init__(self, out: str | Path, glove=None, camera=None, *, metadata: dict | None = None,
                 calibration=None, config: RecorderConfig | None = None,
                 device_configs: dict | None = None, own_devices: bool = True,
                 extrinsics=None, extrinsics_source: str = "") -> None:
        if glove is None and camera is None:
            raise ValueError("nothing to record: no glove and no camera")
        # Checked now (a foreign or malformed document is a ValueError before anything starts);
        # stored when the file is created (root attributes cannot be added under SWMR).
        self.extrinsics = None
        if extrinsics is not None:
            if camera is None:
                raise ValueError("camera extrinsics given but no camera to record")
            from .extrinsics import extrinsics_doc

            self.extrinsics = extrinsics_doc(extrinsics)
        self.extrinsics_source = str(extrinsics_source)
        self.final_path = Path(out)
        self.path = F.partial_path(self.final_path)
        self.cfg = config or RecorderConfig()
        if not (0 < self.cfg.flush_interval_s <= 1.0):
            raise ValueError("flush_interval_s must be in (0, 1] s")
        self.metadata = dict(metadata or {})
        self.calibration = calibration
        self.device_configs = dict(device_configs or {})
        self.own_devices = own_devices
        self.streams: dict[str, _Stream] = {}
        if glove is not None:
            self.streams["glove"] = _Stream("glove", glove)
        if camera is not None:
            self.streams["camera"] = _Stream("camera", camera)
        self._q: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._done = threading.Event()
        self._writer_thread: threading.Thread | None = None
        self._t_start: float | None = None
        self._t_stop: float | None = None
        self._state = "idle"
        self.error: str | None = None
        self.abandoned = False          # a write failed: the file was left as a crash leaves it
        self.result_path: Path | None = None
        self._events_total = 0
        self._glove_times: collections.deque = collections.deque(maxlen=64)
        self._skew_ns: int | None = None
        self._max_skew_ns: int | None = None
        self._lock = threading.Lock()

    # ---- public API ---------------------------------------------------------------------------
    def start(self, block: bool = True) -> "Recorder":
        """Check the output path, start the devices and threads.

        The path checks always happen here (FileExistsError / PermissionError / OSError).
        block=True (CLI): device start errors propagate. block=False (GUI): devices are started
        on a background thread (an OAK pipeline takes seconds); a failure shows as
        ``status().state == 'failed'`` with ``status().error``.
        """
        if self._state != "idle":
            raise RuntimeError("a Recorder records once; make a new one")
        for p in (self.final_path, self.path):
            if p.exists():
                what = "an interrupted recording (run 'capture validate --repair')" \
                    if p == self.path else "a file"
                raise FileExistsError(f"{p} already exists ({what}); choose another --out")
        parent = self.final_path.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OSError(f"cannot create directory {parent}: {e.strerror or e}") from None
        if not os.access(parent, os.W_OK | os.X_OK):
            raise PermissionError(f"cannot write to {parent}: permission denied")
        self._state = "starting"
        self._t_start = time.monotonic()
        if block:
            self._start_devices()
            self._start_threads()
        else:
            def bg() -> None:
                try:
                    self._start_devices()
                except BaseException:
                    return   # state/error set by _start_devices
                self._start_threads()
            threading.Thread(target=bg, daemon=True, name="rec-start").start()
        return self

    def _start_devices(self) -> None:
        started = []
        try:
            # Slow opens (camera pipelines) first, so the glove does not stream into a backlog.
            for st in sorted(self.streams.values(), key=lambda s: s.name != "camera"):
                st.device.start()
                started.append(st)
        except BaseException as e:
            if self.own_devices:
                for st in started:
                    _quiet(st.device.close)
            self.error = first_line(e)
            self._state = "failed"
            self._done.set()       # nothing to finalise: no file was created
            raise

    def _start_threads(self) -> None:
        self._t_start = time.monotonic()
        for st in self.streams.values():
            st.thread = threading.Thread(target=self._pump, args=(st,), daemon=True,
                                         name=f"rec-{st.name}")
            st.thread.start()
        self._writer_thread = threading.Thread(target=self._writer_main, daemon=True,
                                               name="rec-writer")
        self._writer_thread.start()

    def marker(self, text: str = "") -> None:
        """Add a marker event (e.g. 'grasp starts') at the current host time."""
        self._event("marker", text)

    def stop(self, wait: bool = True, timeout: float | None = 60.0) -> Path | None:
        """Stop devices and finalise the file. wait=False returns at once (poll status())."""
        if self._state in ("idle",):
            return None
        self._stop.set()
        if wait:
            self.wait(timeout)
        return self.result_path

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the recording is finalised (or failed). True when done."""
        return self._done.wait(timeout)

    @property
    def done(self) -> bool:
        return self._done.is_set()

    def status(self) -> RecorderStatus:
        now = time.monotonic()
        elapsed = 0.0 if self._t_start is None else (self._t_stop or now) - self._t_start
        streams = {}
        for name, st in self.streams.items():
            ts = list(st.times)
            recent = [t for t in ts if t >= now - 2.0]
            rate = 0.0
            if len(recent) >= 2 and recent[-1] > recent[0]:
                rate = (len(recent) - 1) / (recent[-1] - recent[0])
            dev_state = getattr(getattr(st.device, "state", None), "value", "-")
            streams[name] = StreamStatus(st.written, st.received, rate, st.dropped, st.gaps,
                                         "ended" if st.ended else dev_state)
        path = self.result_path or self.path
        try:
            size = os.stat(path).st_size
        except OSError:
            size = 0
        sk = self._skew_ns
        mx = self._max_skew_ns
        return RecorderStatus(self._state, str(path), str(self.final_path), elapsed, size,
                              streams, None if sk is None else sk / 1e6,
                              None if mx is None else mx / 1e6, self._events_total, self.error)

    # ---- internals: events --------------------------------------------------------------------
    def _event(self, kind: str, detail: str = "", t_ns: int | None = None) -> None:
        self._q.put(("event", (time.monotonic_ns() if t_ns is None else t_ns, kind, detail)))
        self._events_total += 1

    # ---- internals: pumps ------------------------------------------------------------------------
    def _pump(self, st: _Stream) -> None:
        from drivers.device import DeviceError, DeviceState, EndOfStream

        dev = st.device
        last_dropped = dev.counters.dropped
        last_crc = getattr(dev.counters, "checksum_errors", 0)
        last_seq = None
        prev_cam_t = None
        behind = 0
        last_ev_t = max((e[0] for e in list(dev.events)), default=0)
        next_poll = 0.0
        limit = self.cfg.max_pending_camera if st.name == "camera" else self.cfg.max_pending_glove
        while not self._stop.is_set():
            try:
                fr = dev.read(timeout=0.2)
            except TimeoutError:
                fr = None
            except EndOfStream:
                st.ended = True
                self._event("end", f"{st.name}: end of stream")
                return
            except DeviceError as e:
                if self._stop.is_set():
                    return
                self._event("lost", f"{st.name} lost: {e}")
                self._reconnect(st)
                last_dropped = dev.counters.dropped
                continue
            now = time.monotonic()
            if fr is not None:
                st.received += 1
                st.times.append(now)
                if last_seq is not None and fr.seq > last_seq + 1:
                    n = fr.seq - last_seq - 1
                    st.dropped += n
                    st.gaps += 1
                    self._event("gap", f"{st.name}: {n} frames missing (seq {last_seq} -> {fr.seq})")
                last_seq = fr.seq
                if st.name == "glove":
                    self._glove_times.append(fr.t_host_ns)
                    if st.received == 1:
                        bo = getattr(dev, "byte_order", None)
                        self._event("note", f"glove: first frame, firmware byte order {bo or '-'}")
                elif self._glove_times and prev_cam_t is not None:
                    # Skew of the previous camera frame: by now the glove frames around it
                    # (before and after) have arrived.
                    g = np.asarray(self._glove_times) + self.cfg.time_offset_ns
                    d = g - prev_cam_t
                    sk = int(d[np.argmin(np.abs(d))])
                    self._skew_ns = sk
                    if self._max_skew_ns is None or abs(sk) > abs(self._max_skew_ns):
                        self._max_skew_ns = abs(sk)
                if st.name == "camera":
                    prev_cam_t = fr.t_host_ns
                if st.pending >= limit:
                    st.dropped += 1
                    behind += 1      # reported as one event per poll, not one per frame
                else:
                    with self._lock:
                        st.pending += 1
                    self._q.put((st.name, fr))
            if now >= next_poll:   # device counters and events, twice a second
                next_poll = now + 0.5
                if behind:
                    self._event("drop", f"{st.name}: {behind} frames dropped (writer behind)")
                    behind = 0
                d = dev.counters.dropped
                if d > last_dropped:
                    st.dropped += d - last_dropped
                    self._event("drop", f"{st.name}: {d - last_dropped} frames dropped in the "
                                        f"driver queue")
                    last_dropped = d
                crc = getattr(dev.counters, "checksum_errors", 0)
                if crc > last_crc:
                    self._event("drop", f"{st.name}: {crc - last_crc} corrupted frames discarded "
                                        f"(checksum)")
                    st.dropped += crc - last_crc
                    last_crc = crc
                for t, kind, detail in list(dev.events):
                    if t > last_ev_t:
                        last_ev_t = t
                        k = kind if kind in F.EVENT_KINDS else "note"
                        self._event(k, f"{st.name}: {detail}", t_ns=t)
                if getattr(dev, "state", None) is DeviceState.FINISHED and fr is None:
                    st.ended = True
                    self._event("end", f"{st.name}: end of stream")
                    return

    def _reconnect(self, st: _Stream) -> None:
        dev = st.device
        tries = 0
        while not self._stop.wait(self.cfg.reconnect_interval_s):
            tries += 1
            try:
                _quiet(dev.close)
                dev.open()
                dev.start()
            except Exception as e:   # device still gone: keep trying while recording
                if tries == 1 or tries % 10 == 0:
                    self._event("note", f"{st.name}: reconnect attempt {tries} failed: {e}")
                continue
            self._event("reconnect", f"{st.name}: reconnected after {tries} attempt(s)")
            return

    # ---- internals: writer -----------------------------------------------------------------------
    def _writer_main(self) -> None:
        writer = None
        try:
            first_cam, early = self._wait_first_camera()
            writer = self._create_writer(first_cam)
            self._state = "recording"
            self._write_loop(writer, early)
        except BaseException as e:  # report, keep what is on disk
            self._fail(writer, e)
        finally:
            self._stop.set()
            self._t_stop = time.monotonic()
            if self.own_devices:
                for st in self.streams.values():
                    _quiet(st.device.close)
            for st in self.streams.values():
                if st.thread is not None:
                    st.thread.join(timeout=5.0)
            self._done.set()

    def _wait_first_camera(self):
        """Collect queue items until the camera's first frame (or timeout)."""
        early = []
        if "camera" not in self.streams:
            return None, early
        deadline = time.monotonic() + self.cfg.first_frame_timeout_s
        while time.monotonic() < deadline and not self._stop.is_set():
            try:
                item = self._q.get(timeout=0.05)
            except queue.Empty:
                if self.streams["camera"].ended:
                    break
                continue
            early.append(item)
            if item[0] == "camera":
                return item[1], early
        return None, early

    def _create_writer(self, first_cam) -> SessionWriter:
        from drivers.camera import DepthFrame

        kind = shape = intr = None
        points_frame = "camera"
        if first_cam is not None:
            if isinstance(first_cam, DepthFrame):
                kind, shape = "depth", first_cam.depth.shape[:2]
                intr = first_cam.intrinsics.as_dict()
            else:
                kind = "points"
                points_frame = str(getattr(first_cam, "frame", "camera"))
        devices = {n: _describe(st.device) for n, st in self.streams.items()}
        config = {"recorder": asdict(self.cfg), **{k: _asdict(v) for k, v in self.device_configs.items()}}
        for n, st in self.streams.items():
            if n not in config and is_dataclass(getattr(st.device, "config", None)):
                config[n] = asdict(st.device.config)
        attrs = {F.A_META: F.json_attr(self.metadata), F.A_DEVICES: F.json_attr(devices),
                 F.A_CONFIG: F.json_attr(config), F.A_T0_HOST: time.monotonic_ns()}
        if self.extrinsics is not None:
            attrs[F.A_EXTRINSICS] = F.json_attr(self.extrinsics)
            attrs[F.A_EXTRINSICS_SOURCE] = self.extrinsics_source or "recorder"
        glove_attrs = {}
        if "glove" in self.streams:
            calib = self.calibration
            if calib is None:
                from drivers.glove_convert import default_calibration
                calib = default_calibration()
            glove_attrs[F.G_CALIB] = calib.dumps()
        w = SessionWriter(self.path, glove="glove" in self.streams, camera_kind=kind,
                          depth_shape=shape, intrinsics=intr, points_frame=points_frame,
                          attrs=attrs,
                          glove_attrs=glove_attrs, config=self.cfg.writer)
        w.add_events([(time.monotonic_ns(), "start", f"recording started ({', '.join(self.streams)})")])
        if self.extrinsics is not None:
            w.add_events([(time.monotonic_ns(), "note",
                           f"extrinsics stored: {self.extrinsics.get('method')} "
                           f"({attrs[F.A_EXTRINSICS_SOURCE]})")])
        if "camera" in self.streams and kind is None:
            w.add_events([(time.monotonic_ns(), "error",
                           f"camera delivered no frame within {self.cfg.first_frame_timeout_s:g} s:"
                           f" camera not recorded")])
        return w

    def _write_loop(self, w: SessionWriter, early: list) -> None:
        from drivers.camera import DepthFrame

        cfg = self.cfg
        glove_buf, cam_buf, ev_buf = [], [], []
        cam_shape = None if w.camera_kind != "depth" else tuple(w.f[F.C_DEPTH].shape[1:])
        last_write = last_flush = last_room = time.monotonic()
        last_size, rate_bps = 0, 0.0
        pending_items = collections.deque(early)
        stopping = False
        t_end = None if cfg.duration_s is None else self._t_start + cfg.duration_s

        def take(item) -> None:
            kind, obj = item
            if kind == "glove":
                glove_buf.append(obj)
            elif kind == "camera":
                if w.camera_kind is None:
                    self.streams["camera"].dropped += 1
                elif (w.camera_kind == "depth") != isinstance(obj, DepthFrame) or (
                        cam_shape is not None and obj.depth.shape[:2] != cam_shape):
                    self.streams["camera"].dropped += 1
                    ev_buf.append((time.monotonic_ns(), "drop",
                                   f"camera: frame seq {obj.seq} has another kind/size; dropped"))
                else:
                    cam_buf.append(obj)
            elif kind == "event":
                ev_buf.append(obj)

        def write_out() -> None:
            if glove_buf:
                raw = np.stack([g.raw for g in glove_buf])
                w.append_glove(raw, [g.t_host_ns for g in glove_buf], [g.seq for g in glove_buf])
                self._written("glove", len(glove_buf))
                glove_buf.clear()
            if cam_buf:
                th = [c.t_host_ns for c in cam_buf]
                td = [c.t_device_ns for c in cam_buf]
                sq = [c.seq for c in cam_buf]
                if w.camera_kind == "depth":
                    w.append_depth(np.stack([c.depth for c in cam_buf]), th, td, sq)
                else:
                    w.append_points([c.points for c in cam_buf], th, td, sq)
                self._written("camera", len(cam_buf))
                cam_buf.clear()
            if ev_buf:
                w.add_events(ev_buf)
                ev_buf.clear()

        while True:
            while pending_items:
                take(pending_items.popleft())
            if not stopping and (self._stop.is_set() or (t_end is not None and time.monotonic() >= t_end)
                                 or self._all_ended()):
                stopping = True
                self._state = "stopping"
                self._stop.set()
                for st in self.streams.values():   # let pumps finish their last read
                    if st.thread is not None:
                        st.thread.join(timeout=5.0)
            try:
                item = self._q.get(timeout=0.02)
                take(item)
                # drain what is there without waiting
                while True:
                    try:
                        take(self._q.get_nowait())
                    except queue.Empty:
                        break
            except queue.Empty:
                if stopping:
                    break
            now = time.monotonic()
            if not stopping and now - last_room >= 0.25:
                size = _size(w.path)
                rate_bps = max(0.8 * rate_bps, (size - last_size) / max(now - last_room, 1e-3))
                last_size, last_room = size, now
                reserve = cfg.disk_reserve_bytes
                if reserve is None:
                    reserve = 4_000_000 + int(2.0 * rate_bps)
                room = free_bytes(w.path)
                if room < reserve:
                    ev_buf.append((time.monotonic_ns(), "disk_full",
                                   f"{room / 1e6:.1f} MB left (reserve {reserve / 1e6:.1f} MB): stopping"))
                    self.error = (f"disk full: only {room / 1e6:.1f} MB left for {self.final_path}; "
                                  f"recording stopped and saved")
                    self._stop.set()
            if now - last_write >= cfg.write_interval_s or len(cam_buf) >= 16 or len(glove_buf) >= 256:
                write_out()
                last_write = now
            if now - last_flush >= cfg.flush_interval_s:
                w.flush()
                last_flush = now
        write_out()
        self._finalise(w)

    def _written(self, name: str, n: int) -> None:
        st = self.streams[name]
        st.written += n
        with self._lock:
            st.pending -= n

    def _all_ended(self) -> bool:
        return all(st.ended for st in self.streams.values())

    def _finalise(self, w: SessionWriter) -> None:
        counts = {n: st.written for n, st in self.streams.items()}
        drops = {n: st.dropped for n, st in self.streams.items()}
        elapsed = time.monotonic() - (self._t_start or time.monotonic())
        w.add_events([(time.monotonic_ns(), "stop",
                       "recording stopped: " + ", ".join(f"{n} {c} frames" for n, c in counts.items()))])
        w.flush()
        final = {"stop_utc": _utc_now(), "duration_s": elapsed, "frames": counts,
                 "dropped": drops, "clean": True}
        devices = {n: _describe(st.device) for n, st in self.streams.items()}
        self.result_path = w.close(final=final, devices=devices, final_name=self.final_path)
        self._state = "stopped"

    def _fail(self, w: SessionWriter | None, e: BaseException) -> None:
        if w is not None and is_disk_full(e):
            msg = (f"disk full while writing {self.path}: recording stopped; frames written "
                   f"before are kept (run 'capture validate --repair {self.path}')")
            _quiet(lambda: w.add_events([(time.monotonic_ns(), "disk_full", str(e)[:200])]))
            _quiet(w.flush)
        else:
            first = first_line(e)
            msg = f"{first}" if w is None else (f"recording stopped: {first}; frames written "
                                                 f"before are kept in {self.path}")
            if w is not None:
                _quiet(lambda: w.add_events([(time.monotonic_ns(), "error", first[:200])]))
                _quiet(w.flush)
        if w is not None:
            w.abort()
            self.abandoned = True
            self.result_path = self.path if self.path.exists() else None
        self.error = msg
        self._state = "failed"


def _size(p: Path) -> int:
    try:
        return os.stat(p).st_size
    except OSError:
        return 0


def _describe(dev) -> dict:
    try:
        return dict(dev.describe())
    except Exception as e:
        return {"kind": getattr(dev, "kind", "?"), "describe_error": str(e)}


def _utc_now() -> str:
    from .writer import utc_iso

    return utc_iso()


def _quiet(fn) -> Any:
    try:
        return fn()
    except Exception:
        return None
