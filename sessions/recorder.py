"""Recorder: glove and camera threads -> one queue -> the single writer thread -> session file.

Threads:
- one *pump* per device (``record_streams.Pump``): blocks in ``device.read()``, stamps nothing
  (frames carry their own host times), counts drops and sequence gaps, copies device events, and
  puts frames on the queue. A lost device that does not reconnect by itself is retried every
  ``reconnect_interval_s`` (``record_reconnect``) while the other keeps recording; the gap is
  recorded as events.
- one *writer* (``record_writer.WriteLoop``, the ``SessionWriter`` owner): creates the file once
  the camera's first frame tells its kind and size (attributes from ``record_meta``), batches
  frames, compresses, flushes at least every ``flush_interval_s``, watches the free disk space,
  and finalises (state flag, summary, rename ``.partial`` -> final) on stop.

``status()`` is a cheap snapshot for a live line or a GUI and never blocks; ``start()``,
``marker()`` and ``stop(wait=False)`` never block either.

Most callers record through ``sessions.record`` (a ``RecordRequest`` -> devices -> Recorder);
the Recorder itself takes device objects.
"""
from __future__ import annotations

import queue
import threading
import time
from pathlib import Path

from drivers.errors import first_line

from . import format as F
from .extrinsics import extrinsics_doc
from .record_meta import CameraLayout, glove_attrs, opening_events, root_attrs
from .record_streams import Pump, SkewMeter, StreamState
from .record_types import RecorderConfig, RecorderStatus, StreamStatus
from .record_writer import WriteLoop, check_output, failure_message, file_size, finalise
from .writer import SessionWriter

__all__ = ["Recorder", "RecorderConfig", "RecorderStatus", "StreamStatus"]


class Recorder:
    """Record a glove and/or a camera (StreamDevice objects) into one session file.

    out: final file name (``.h5``); the file is written as ``out + '.partial'`` and renamed on a
    clean stop. metadata: subject/object/task/notes (any JSON). calibration: the glove
    calibration to snapshot (default: the built-in table; its ``drift`` settings make readers
    drift-correct the forces). extrinsics: camera -> world calibration to snapshot (a
    calib.files.Extrinsics, its JSON document or a file path; checked here), with
    ``extrinsics_source`` saying where it came from. own_devices: close the devices when the
    recording ends (False: they are the caller's and keep streaming).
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
        self.streams: dict[str, StreamState] = {}
        if glove is not None:
            self.streams["glove"] = StreamState("glove", glove)
        if camera is not None:
            self.streams["camera"] = StreamState("camera", camera)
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
        self._skew = SkewMeter(self.cfg.time_offset_ns)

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
        check_output(self.final_path, self.path)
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
        streams = {name: st.status(now) for name, st in self.streams.items()}
        path = self.result_path or self.path
        sk, mx = self._skew.skew_ns, self._skew.max_skew_ns
        return RecorderStatus(self._state, str(path), str(self.final_path), elapsed,
                              file_size(path), streams, None if sk is None else sk / 1e6,
                              None if mx is None else mx / 1e6, self._events_total, self.error)

    # ---- internals: start ---------------------------------------------------------------------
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
        cfg = self.cfg
        for st in self.streams.values():
            pump = Pump(st, stop=self._stop, emit=self._event, out=self._q,
                        max_pending=cfg.max_pending_camera if st.name == "camera"
                        else cfg.max_pending_glove,
                        skew=self._skew, reconnect_interval_s=cfg.reconnect_interval_s)
            st.thread = threading.Thread(target=pump.run, daemon=True, name=f"rec-{st.name}")
            st.thread.start()
        self._writer_thread = threading.Thread(target=self._writer_main, daemon=True,
                                               name="rec-writer")
        self._writer_thread.start()

    def _event(self, kind: str, detail: str = "", t_ns: int | None = None) -> None:
        self._q.put(("event", (time.monotonic_ns() if t_ns is None else t_ns, kind, detail)))
        self._events_total += 1

    # ---- internals: writer thread -------------------------------------------------------------
    def _writer_main(self) -> None:
        writer = None
        try:
            first_cam, early = self._wait_first_camera()
            writer = self._create_writer(CameraLayout.of(first_cam))
            self._state = "recording"
            t_end = None if self.cfg.duration_s is None else self._t_start + self.cfg.duration_s
            WriteLoop(writer, self._q, self._stop, self.streams, self.cfg, t_end,
                      self.final_path, on_stopping=self._stopping,
                      on_disk_short=self._set_error).run(early)
            self.result_path = finalise(writer, self.streams, self._t_start, self.final_path)
            self._state = "stopped"
            failed = [st.failed for st in self.streams.values() if st.failed]
            if failed and self.error is None:
                self.error = (f"{failed[0]}; the recording is saved in {self.result_path} "
                              f"(marked not clean)")
        except BaseException as e:  # report, keep what is on disk
            self.error = failure_message(writer, e, self.path)
            if writer is not None:
                self.abandoned = True
                self.result_path = self.path if self.path.exists() else None
            self._state = "failed"
        finally:
            self._stop.set()
            self._t_stop = time.monotonic()
            if self.own_devices:
                for st in self.streams.values():
                    _quiet(st.device.close)
            self._join_pumps()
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
        self.streams["camera"].note = (f"not recorded: no frame within "
                                       f"{self.cfg.first_frame_timeout_s:g} s")
        return None, early

    def _create_writer(self, cam: CameraLayout) -> SessionWriter:
        devices = {n: st.device for n, st in self.streams.items()}
        attrs = root_attrs(self.metadata, devices, self.cfg, self.device_configs,
                           self.extrinsics, self.extrinsics_source)
        g_attrs = glove_attrs(self.calibration) if "glove" in self.streams else {}
        w = SessionWriter(self.path, glove="glove" in self.streams, camera_kind=cam.kind,
                          depth_shape=cam.shape, intrinsics=cam.intrinsics,
                          points_frame=cam.points_frame, attrs=attrs, glove_attrs=g_attrs,
                          config=self.cfg.writer, glove_receive_times="glove" in self.streams,
                          color=cam.color)
        w.add_events(opening_events(list(self.streams), attrs, self.extrinsics, cam, self.cfg))
        return w

    def _stopping(self) -> None:
        """Stopping begins: the pumps finish their last read, so their frames are queued."""
        self._state = "stopping"
        self._stop.set()
        self._join_pumps()

    def _join_pumps(self) -> None:
        for st in self.streams.values():
            if st.thread is not None:
                st.thread.join(timeout=5.0)

    def _set_error(self, msg: str) -> None:
        self.error = msg


def _quiet(fn) -> None:
    try:
        fn()
    except Exception:
        pass
