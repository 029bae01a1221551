"""Recording a session as one procedure: a ``RecordRequest`` in, a finished session file out.

``capture record``, ``capture demo`` and the desktop app's recording panel all record through
here, so they open devices, snapshot calibrations and handle a lost device the same way:

- ``RecordRequest``: what to record (device specs as the command line spells them), where,
  with which metadata, calibration and extrinsics, for how long. Checked in ``__post_init__``;
  every problem is one line (ValueError).
- ``Recording``: one recording of a request. It opens the devices the request names (or borrows
  devices the caller already streams from, e.g. the app's), builds the ``Recorder`` and offers
  ``start`` / ``stop`` / ``status`` / ``marker`` / ``wait``, none of which block unless asked.
- ``record_session(req, ...)``: the blocking form: record until the duration, the end of the
  sources, or ``stop_event``; returns a ``RecordResult``.

Lost devices: a device that can reconnect by itself (a glove on a port or URL, an OAK camera)
is set to do so for the recording (``RecordRequest.reconnect``), borrowed devices included; the
recorder retries only devices that cannot (replay and synthetic sources, the emulated glove).
"""
from __future__ import annotations

import datetime as _dt
import os
import threading
from dataclasses import FrozenInstanceError, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

from calib.files import Extrinsics
from drivers.errors import CalibrationError, first_line
from drivers.glove_convert import GloveCalibration, default_calibration
from drivers.glove_spec import DEFAULT_BAUD
from drivers.oak import oak_settings_for
from drivers.sources import GLOVE_LINK_SETTINGS
from drivers.virtual_glove import VirtualGloveConfig

from .record_types import RecorderConfig, RecorderStatus
from .recorder import Recorder
from .sources import open_camera, open_glove

DEFAULT_GLOVE_RATE_HZ = 40.0
RECORDINGS_DIR = "recordings"


def default_out(folder: str | Path = RECORDINGS_DIR, prefix: str = "") -> Path:
    """``folder/<prefix><UTC time stamp>.h5`` (e.g. ``recordings/20250101T120000Z.h5``)."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return Path(folder) / f"{prefix}{stamp}.h5"


def _spec(s: str | None) -> str | None:
    s = (s or "").strip()
    return None if s in ("", "none") else s


@dataclass
class RecordRequest:
    """What to record, where and how (every field is checked here; errors are one line).

    out: the session file (``.h5``; default ``recordings/<UTC time stamp>.h5``); written as
    ``out.partial`` and renamed when finished. glove: ``emulated`` (a virtual glove started for
    the recording), a serial port path or a pyserial URL; None / ``none``: no glove. camera: a
    camera spec (``sessions.sources.CAMERA_SPECS``: ``oak[:ID]``, ``replay:PATH``,
    ``synthetic[:FPS]``); None / ``none``: no camera. metadata: subject, object, task, notes and
    anything else JSON can hold, stored as given. calibration: the glove calibration to snapshot
    (a file path or a ``GloveCalibration``; default the built-in table). extrinsics: camera ->
    world calibration to snapshot (a file path, a ``calib.files.Extrinsics`` or its document),
    with ``extrinsics_source`` saying where it came from. duration_s: stop after this many
    seconds (None: until stopped or the sources end). disk_reserve_bytes: stop cleanly when less
    is free (None: 4 MB + 2 s of data). glove_baud: serial line rate, baud. glove_rate_hz: frame
    rate of the emulated glove. replay_rate_hz / replay_loop: pace (None: the source's own
    timing) and looping of a ``replay:`` camera. reconnect: a lost device that can reconnect by
    itself does so (glove on a port or URL, OAK camera); False leaves devices as they are built
    (the recorder's retry loop still re-opens a lost device every
    ``recorder.reconnect_interval_s``). recorder: the recorder's settings; ``duration_s`` and
    ``disk_reserve_bytes`` above replace its fields of the same name. glove_settings: further
    link settings of a glove on a port or URL (``drivers.sources.GLOVE_LINK_SETTINGS``:
    ``exclusive``, ``dtr``, ``rts``, ``stall_timeout_s``, ...). camera_settings: config fields of
    the camera (``drivers.oak.OakConfig`` fields for an OAK, ``capture record --oak-*``).
    """

    out: str | Path | None = None
    glove: str | None = None
    camera: str | None = None
    metadata: dict = field(default_factory=dict)
    calibration: Any = None
    extrinsics: Any = None
    extrinsics_source: str = ""
    duration_s: float | None = None
    disk_reserve_bytes: int | None = None
    glove_baud: int = DEFAULT_BAUD
    glove_rate_hz: float = DEFAULT_GLOVE_RATE_HZ
    replay_rate_hz: float | None = None
    replay_loop: bool = False
    reconnect: bool = True
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    glove_settings: dict = field(default_factory=dict)
    camera_settings: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.glove = _spec(self.glove)
        self.camera = _spec(self.camera)
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"recording duration must be > 0 s, got {self.duration_s:g}")
        if not self.glove_rate_hz > 0:
            raise ValueError(f"emulated glove rate must be > 0 Hz, got {self.glove_rate_hz:g}")
        if self.glove is None and self.camera is None:
            raise ValueError("nothing to record: give a glove and/or a camera")
        if self.disk_reserve_bytes is not None and self.disk_reserve_bytes < 0:
            raise ValueError(f"disk reserve must be >= 0 bytes, got {self.disk_reserve_bytes}")
        if self.replay_rate_hz is not None and not self.replay_rate_hz > 0:
            raise ValueError(f"replay rate must be > 0 fps, got {self.replay_rate_hz:g}")
        if not int(self.glove_baud) > 0:
            raise ValueError(f"glove baud rate must be > 0, got {self.glove_baud}")
        if self.extrinsics is not None and self.camera is None:
            raise ValueError("camera extrinsics given but no camera to record")
        self.out = Path(self.out) if self.out is not None else default_out()
        if self.out.is_dir():
            raise ValueError(f"{self.out} is a directory; --out names the session file to "
                             f"write (e.g. {self.out / 'session.h5'})")
        if self.out.suffix != ".h5":
            raise ValueError(f"{self.out}: a session file name must end in .h5")
        if not isinstance(self.metadata, dict):
            raise ValueError("recording metadata must be a dict (subject, object, task, notes)")
        if not isinstance(self.recorder, RecorderConfig):
            raise ValueError("recorder settings must be a RecorderConfig")
        self.glove_settings = dict(self.glove_settings or {})
        self.camera_settings = dict(self.camera_settings or {})
        unknown = set(self.glove_settings) - set(GLOVE_LINK_SETTINGS) - {"emulator_config"}
        if unknown:
            raise ValueError(f"unknown glove settings: {', '.join(sorted(unknown))}")
        if self.glove_settings and self.glove in (None, "emulated"):
            raise ValueError("glove link settings apply to a glove on a port or URL, not to "
                             f"{self.glove or 'no glove'}")
        if self.camera_settings:
            if self.camera is None:
                raise ValueError("camera settings given but no camera to record")
            oak_settings_for(self.camera, self.camera_settings)   # one-line ValueError

    def recorder_config(self) -> RecorderConfig:
        return replace(self.recorder, duration_s=self.duration_s,
                       disk_reserve_bytes=self.disk_reserve_bytes)


@dataclass
class RecordDevices:
    """The devices of one recording. configs: settings to store in the session's ``config``
    attribute by name (the recorder adds the config dataclass of any device not named).
    owned: the recording opened them and closes them at the end; borrowed ones keep streaming."""

    glove: Any = None
    camera: Any = None
    configs: dict = field(default_factory=dict)
    owned: bool = True

    @classmethod
    def borrowed(cls, glove=None, camera=None) -> "RecordDevices":
        """Devices the caller already streams from (the app's): recorded, left running."""
        devs = cls(glove, camera, owned=False)
        devs.configs = devs.current_configs()
        return devs

    def current_configs(self) -> dict:
        """The devices' configs as they are now (and the virtual glove's behind an emulated
        glove), by the names the session stores them under."""
        configs = {}
        glove, camera = self.glove, self.camera
        if glove is not None and getattr(glove, "config", None) is not None:
            configs["glove"] = glove.config
            emu = getattr(getattr(glove, "emulator", None), "config", None)
            if emu is not None:
                configs["glove_emulator"] = emu
        if camera is not None and getattr(camera, "config", None) is not None:
            configs["camera"] = camera.config
        return configs

    def close(self) -> None:
        for dev in (self.glove, self.camera):
            if dev is not None:
                try:
                    dev.close()
                except Exception:
                    pass


def open_devices(req: RecordRequest) -> RecordDevices:
    """Build (not start) the devices a request names. The one place a recording turns specs into
    devices."""
    devs = RecordDevices()
    try:
        if req.glove is not None:
            emulated = req.glove == "emulated"
            # Over 39 Hz a 921600-baud line cannot carry the frames: the emulator then sends as
            # fast as the pty takes them.
            emu = VirtualGloveConfig(rate_hz=req.glove_rate_hz,
                                     baudrate=0 if req.glove_rate_hz > 39 else 921600)
            devs.glove = open_glove(req.glove, baudrate=int(req.glove_baud),
                                    reconnect=req.reconnect and not emulated, emulator_config=emu,
                                    **req.glove_settings)
            devs.configs["glove"] = devs.glove.config
            if emulated:
                devs.configs["glove_emulator"] = emu
        kw = {}
        if req.camera is not None and req.camera.startswith("replay:"):
            kw = {"rate_hz": req.replay_rate_hz, "loop": req.replay_loop}
        devs.camera = open_camera(req.camera, **kw, **req.camera_settings)
    except BaseException:
        devs.close()
        raise
    return devs


def load_calibration(calibration):
    """The glove calibration to snapshot: a ``GloveCalibration`` as given, a file loaded, or the
    built-in table for None."""
    if calibration is None:
        return default_calibration()
    if isinstance(calibration, (str, Path)):
        return GloveCalibration.load(calibration)
    return calibration


def load_extrinsics(extrinsics, source: str = "") -> tuple[Any, str]:
    """(extrinsics, source): a file path is loaded (``calib.files.Extrinsics``) and names itself
    as the source unless one is given; objects and documents pass through (the recorder checks
    them)."""
    if extrinsics is None:
        return None, source
    if isinstance(extrinsics, (str, Path)):
        try:
            ext = Extrinsics.load(extrinsics)
        except CalibrationError as e:
            raise CalibrationError(f"extrinsics {extrinsics}: {first_line(e)}") from None
        return ext, source or f"file {os.path.abspath(extrinsics)}"
    return extrinsics, source


def _self_reconnect(dev) -> Callable[[], None]:
    """Switch on a borrowed device's own reconnect (glove on a port or URL, OAK) for the
    recording; returns the undo. A device without one, or whose config cannot be changed, is
    left alone (the recorder's retry loop covers it)."""
    cfg = getattr(dev, "config", None)
    if (cfg is None or getattr(cfg, "reconnect", True) is not False
            or getattr(dev, "emulator", None) is not None):
        return lambda: None
    try:
        cfg.reconnect = True
        return lambda: setattr(cfg, "reconnect", False)
    except (FrozenInstanceError, AttributeError, TypeError):
        pass
    try:
        dev.config = replace(cfg, reconnect=True)
        return lambda: setattr(dev, "config", cfg)
    except Exception:
        return lambda: None


@dataclass(frozen=True)
class RecordResult:
    """How a recording ended. path: the finished file (the ``.partial`` when a write failed and
    the file was left as a crash leaves it; None when no file was made). abandoned: a write
    failed (the HDF5 library should not tear down in this process: leave with ``os._exit``)."""

    path: Path | None
    status: RecorderStatus
    error: str | None
    abandoned: bool

    @property
    def ok(self) -> bool:
        return self.error is None and not self.abandoned

    @property
    def frames(self) -> int:
        return sum(s.frames for s in self.status.streams.values())


class Recording:
    """One recording of a request: devices (opened here, or ``devices`` borrowed from the
    caller), the ``Recorder``, start / stop / status.

    The calibration and extrinsics files are read and the devices built in the constructor
    (errors are one line; nothing is left open). ``start`` checks the output path and starts
    the devices.
    """

    def __init__(self, req: RecordRequest, devices: RecordDevices | None = None) -> None:
        self.request = req
        calibration = load_calibration(req.calibration)
        extrinsics, ext_source = load_extrinsics(req.extrinsics, req.extrinsics_source)
        if devices is not None:
            for name, spec in (("glove", req.glove), ("camera", req.camera)):
                if (spec is None) != (getattr(devices, name) is None):
                    raise ValueError(f"the request's {name} ({spec or 'none'}) does not match "
                                     f"the devices given")
        self.devices = devices if devices is not None else open_devices(req)
        try:
            self.recorder = Recorder(req.out, self.devices.glove, self.devices.camera,
                                     metadata=req.metadata, calibration=calibration,
                                     config=req.recorder_config(),
                                     device_configs=self.devices.configs,
                                     own_devices=self.devices.owned, extrinsics=extrinsics,
                                     extrinsics_source=ext_source)
        except BaseException:
            if self.devices.owned:
                self.devices.close()
            raise
        self._undo: list[Callable[[], None]] = []
        self._released = False
        self._lock = threading.Lock()

    # ---- control --------------------------------------------------------------------------------
    def start(self, block: bool = True) -> "Recording":
        """Start recording (see ``Recorder.start``: path errors always raise here; block=False
        starts the devices in the background and reports a failure in ``status()``)."""
        d = self.devices
        if not d.owned:
            if self.request.reconnect:
                self._undo = [_self_reconnect(dev) for dev in (d.glove, d.camera) if dev is not None]
                # A frozen config is replaced, not changed: store the one in use.
                d.configs = d.current_configs()
                self.recorder.device_configs = dict(d.configs)
            # Frames queued before the start belong to no recording.
            for dev in (d.glove, d.camera):
                if dev is not None:
                    dev.read_available()
        try:
            self.recorder.start(block=block)
        except BaseException:
            self._release()
            if d.owned:
                d.close()
            raise
        return self

    def stop(self, wait: bool = True, timeout: float | None = 60.0) -> Path | None:
        """Stop and finalise; wait=False returns at once (poll ``status()`` / ``done``)."""
        path = self.recorder.stop(wait=wait, timeout=timeout)
        if self.recorder.done:
            self._release()
        return path

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the recording is finalised (or failed). True when done."""
        done = self.recorder.wait(timeout)
        if done:
            self._release()
        return done

    def marker(self, text: str = "") -> None:
        """A marker event (e.g. 'grasp starts') at the current host time."""
        self.recorder.marker(text)

    def status(self) -> RecorderStatus:
        return self.recorder.status()

    def result(self) -> RecordResult:
        r = self.recorder
        return RecordResult(r.result_path, r.status(), r.error, r.abandoned)

    def _release(self) -> None:
        """Borrowed devices get their own reconnect setting back once the recording is over
        (or did not start)."""
        with self._lock:
            if self._released:
                return
            self._released = True
            undo, self._undo = self._undo, []
        for fn in undo:
            fn()

    # ---- what the recorder knows ------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.recorder.done

    @property
    def error(self) -> str | None:
        return self.recorder.error

    @property
    def abandoned(self) -> bool:
        return self.recorder.abandoned

    @property
    def path(self) -> Path:
        """The file being written (``.partial``)."""
        return self.recorder.path

    @property
    def final_path(self) -> Path:
        return self.recorder.final_path

    @property
    def result_path(self) -> Path | None:
        return self.recorder.result_path


def record_session(req: RecordRequest, devices: RecordDevices | None = None, *,
                   on_start: Callable[[Recording], None] | None = None,
                   on_status: Callable[[RecorderStatus], None] | None = None,
                   stop_event: threading.Event | None = None,
                   poll_s: float = 0.1) -> RecordResult:
    """Record ``req`` until its duration, the end of its sources or ``stop_event``; the file is
    finalised whatever happens in the callbacks.

    devices: borrowed devices to record instead of opening the request's (see ``Recording``).
    on_start(recording): once, when recording has started. on_status(status): every ``poll_s``
    seconds while recording. Start errors (devices, output path) raise, one line each; how the
    recording ended is in the result.
    """
    rec = Recording(req, devices).start()
    try:
        if on_start is not None:
            on_start(rec)
        while not rec.wait(poll_s):
            if stop_event is not None and stop_event.is_set():
                rec.stop(wait=False)
            if on_status is not None:
                on_status(rec.status())
    finally:
        if not rec.done:          # a callback raised: still finalise the file
            rec.stop(wait=True)
    return rec.result()
