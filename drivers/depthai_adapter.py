"""Everything that touches ``depthai`` (Luxonis OAK cameras, depthai 3.x API) lives here.

The rest of the suite sees three things only:

* :func:`list_devices` - attached devices as plain dicts, *without* opening them
  (``dai.Device.getAllAvailableDevices()``, run in a child process with a timeout);
* :class:`OakStream` - one opened device running a stereo-depth pipeline, returning
  :class:`RawDepth` records (numpy arrays and ints, no depthai objects);
* :func:`depthai_version`.

The depthai module is obtained through :func:`load_depthai`; tests replace that function (or
pass ``dai=`` explicitly) with a fake module that implements exactly the calls used below, so
the whole driver runs without hardware.

Telemetry: before depthai is first imported, :func:`configure_environment` sets (unless the user
already set them) ``DEPTHAI_TELEMETRY=0`` (depthai 3.x anonymous usage telemetry off),
``DEPTHAI_DISABLE_CRASHDUMP_COLLECTION=1`` and ``DEPTHAI_CRASHDUMP=0`` (no automatic crash-dump
upload), ``DEPTHAI_DISABLE_STARTUP_NOTIFICATIONS=1``, ``DEPTHAI_ZOO_INTERNET_CHECK=0`` (no
network probe) and ``DEPTHAI_LEVEL=error`` (depthai's own log prints warnings such as "USB
protocol not available" to stdout on import).

Timestamps: ``ImgFrame.getTimestamp(dai.CameraExposureOffset.MIDDLE)`` is the middle of the
frame's exposure (the plain ``getTimestamp()`` is its end; a binding without the offset overload
falls back to it), already converted by depthai
into the host's ``dai::Clock`` (``std::chrono::steady_clock``; depthai keeps device and host in
sync). On Linux that clock is CLOCK_MONOTONIC, the clock of ``time.monotonic_ns()``; elsewhere
the two steady clocks may differ by a constant. :class:`ClockMap` measures that constant once at
start (bracketing ``dai.Clock.now()`` between two ``time.monotonic_ns()`` reads, best of 16) and
adds it, so ``t_host_ns`` is in the same domain as glove frames. ``getTimestampDevice()`` (the
device's own monotonic clock) is passed through unchanged as ``t_device_ns``.
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import numpy as np

from .device import DeviceError, DeviceLost, DeviceNotFound
from .errors import first_line

TELEMETRY_ENV = {
    "DEPTHAI_TELEMETRY": "0",
    "DEPTHAI_DISABLE_CRASHDUMP_COLLECTION": "1",
    "DEPTHAI_CRASHDUMP": "0",
    "DEPTHAI_DISABLE_STARTUP_NOTIFICATIONS": "1",
    "DEPTHAI_ZOO_INTERNET_CHECK": "0",
    "DEPTHAI_LEVEL": "error",
}

DISCOVERY_TIMEOUT_S = 5.0

_dai_module = None
_dai_lock = threading.Lock()


def configure_environment() -> None:
    """Telemetry / crash-dump upload off and quiet logging, unless the user set them."""
    for k, v in TELEMETRY_ENV.items():
        os.environ.setdefault(k, v)


def load_depthai():
    """The depthai module (imported once, after :func:`configure_environment`)."""
    global _dai_module
    with _dai_lock:
        if _dai_module is None:
            configure_environment()
            try:
                import depthai  # noqa: WPS433 (only place depthai is imported)
            except ImportError as e:
                raise DeviceError(f"depthai is not installed ({e}); pip install 'depthai>=3,<4'")
            ver = getattr(depthai, "__version__", "0")
            if not str(ver).split(".")[0].isdigit() or int(str(ver).split(".")[0]) < 3:
                raise DeviceError(f"depthai {ver} found, but the OAK driver needs depthai 3.x")
            _dai_module = depthai
        return _dai_module


def depthai_version(dai=None) -> str:
    try:
        return str((dai or load_depthai()).__version__)
    except DeviceError:
        return "not installed"


def _enum_name(v) -> str:
    name = getattr(v, "name", None)
    s = str(name if name is not None else v)
    return s.rsplit(".", 1)[-1]


# ---- discovery ---------------------------------------------------------------------------------
def list_devices(timeout_s: float = DISCOVERY_TIMEOUT_S, dai=None) -> list[dict]:
    """Available OAK devices as dicts (id, name, state, protocol, platform); never opens one.

    ``getAllAvailableDevices`` searches USB and the network (about 0.5 s with nothing attached);
    it runs in a daemon thread so a wedged USB stack cannot hang the caller: after ``timeout_s``
    this returns what it has (nothing) and raises no error.
    """
    dai = dai or load_depthai()
    if dai is _dai_module:
        # The real search can hang while holding the GIL (seen with depthai 3.12 after several
        # searches in one process), which no thread timeout can escape: ask a child process.
        return _list_in_subprocess(timeout_s)
    box: dict[str, Any] = {}

    def work():
        try:
            box["infos"] = list(dai.Device.getAllAvailableDevices())
        except Exception as e:  # a broken stack reports, it does not crash discovery
            box["error"] = e

    t = threading.Thread(target=work, name="oak-discovery", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        raise DeviceError(f"OAK discovery did not finish within {timeout_s:.1f} s")
    if "error" in box:
        raise DeviceError(f"OAK discovery failed: {box['error']}")
    return [_info_dict(info) for info in box.get("infos", [])]


_DISCOVERY_SCRIPT = r"""
import json, sys
sys.path[:0] = json.loads(sys.argv[1])
from drivers import depthai_adapter as a
dai = a.load_depthai()
infos = list(dai.Device.getAllAvailableDevices())
print(json.dumps([a._info_dict(i) for i in infos]))
"""


def _info_dict(info) -> dict:
    return {
        "kind": "oak",
        "id": str(info.getDeviceId()),
        "name": str(getattr(info, "name", "") or ""),
        "state": _enum_name(info.state).replace("X_LINK_", "").lower(),
        "protocol": _enum_name(info.protocol).replace("X_LINK_", "").lower(),
        "platform": _enum_name(info.platform).replace("X_LINK_", "").lower(),
    }


def _list_in_subprocess(timeout_s: float) -> list[dict]:
    import json
    import subprocess
    import sys

    configure_environment()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        proc = subprocess.run([sys.executable, "-c", _DISCOVERY_SCRIPT, json.dumps([root])],
                              capture_output=True, text=True, timeout=timeout_s + 5.0,
                              env=os.environ.copy())
    except subprocess.TimeoutExpired:
        raise DeviceError(f"OAK discovery did not finish within {timeout_s:.1f} s") from None
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("[")]
    if proc.returncode != 0 or not lines:
        err = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise DeviceError(f"OAK discovery failed: {err}")
    return json.loads(lines[-1])


# ---- clocks ------------------------------------------------------------------------------------
def td_to_ns(td: timedelta) -> int:
    """datetime.timedelta -> integer nanoseconds (exact: timedelta has microsecond resolution)."""
    return ((td.days * 86400 + td.seconds) * 1_000_000 + td.microseconds) * 1000


class ClockMap:
    """Offset from depthai's host clock (``dai.Clock.now()``) to ``time.monotonic_ns()``."""

    def __init__(self, dai, samples: int = 16) -> None:
        best = None
        for _ in range(samples):
            a = time.monotonic_ns()
            c = td_to_ns(dai.Clock.now())
            b = time.monotonic_ns()
            if best is None or b - a < best[0]:
                best = (b - a, (a + b) // 2 - c)
        self.uncertainty_ns, self.offset_ns = best
        # dai.Clock.now() is a timedelta (whole microseconds): an offset within that is zero
        if abs(self.offset_ns) <= max(self.uncertainty_ns, 2000):
            self.offset_ns = 0

    def to_host_ns(self, td: timedelta) -> int:
        return td_to_ns(td) + self.offset_ns


# ---- the running pipeline ----------------------------------------------------------------------
@dataclass
class RawDepth:
    """One depth frame as plain data. depth: (H, W) uint16 mm; K: 3x3 intrinsics for this image
    (from the frame's ImgTransformation when valid, else calibration); color: (H', W', 3) uint8
    BGR or None."""

    depth: np.ndarray
    K: np.ndarray
    width: int
    height: int
    t_host_ns: int
    t_device_ns: int
    seq: int
    intrinsics_source: str = "frame"
    color: np.ndarray | None = None
    color_K: np.ndarray | None = None          # 3x3 intrinsics of ``color`` (its own camera)
    color_dist: np.ndarray | None = None       # its distortion coefficients (OpenCV order)


@dataclass
class StreamSettings:
    """What :class:`OakStream` needs from OakConfig (kept plain so the adapter has no driver
    imports)."""

    width: int = 640
    height: int = 400
    fps: float = 30.0
    preset: str = "DEFAULT"
    lr_check: bool = True
    subpixel: bool = True
    extended_disparity: bool = True
    confidence_threshold: int | None = None
    median: str = "3x3"
    speckle: bool = True
    spatial: bool = True
    temporal: bool = False
    min_depth_mm: int = 150
    max_depth_mm: int = 1500
    align_to_color: bool = False
    color: bool = False
    color_width: int = 640
    color_height: int = 400
    queue_size: int = 4
    # None: keep the stereo preset's value / leave the emitter as the device starts
    speckle_range: int | None = None
    spatial_alpha: float | None = None
    spatial_delta: int | None = None
    spatial_hole_filling_radius: int | None = None
    spatial_iterations: int | None = None
    temporal_alpha: float | None = None
    temporal_persistency: str | None = None
    decimation_factor: int | None = None
    ir_dot_intensity: float | None = None
    ir_flood_intensity: float | None = None

    @property
    def depth_size(self) -> tuple[int, int]:
        """Depth output size before decimation: the colour size when aligned to colour."""
        if self.align_to_color:
            return int(self.color_width), int(self.color_height)
        return int(self.width), int(self.height)


MEDIAN = {"off": "MEDIAN_OFF", "3x3": "KERNEL_3x3", "5x5": "KERNEL_5x5", "7x7": "KERNEL_7x7"}

_OPTIONAL_FILTER_PARAMS = (
    # (StreamSettings field, postProcessing filter, its field, type)
    ("speckle_range", "speckleFilter", "speckleRange", int),
    ("spatial_alpha", "spatialFilter", "alpha", float),
    ("spatial_delta", "spatialFilter", "delta", int),
    ("spatial_hole_filling_radius", "spatialFilter", "holeFillingRadius", int),
    ("spatial_iterations", "spatialFilter", "numIterations", int),
    ("temporal_alpha", "temporalFilter", "alpha", float),
    ("decimation_factor", "decimationFilter", "decimationFactor", int),
)
"""Filter parameters that are set only when given (None keeps the preset's value)."""


def apply_stereo_config(dai, cfg, s: StreamSettings) -> None:
    """Confidence, median and post-filters onto a ``dai.StereoDepthConfig`` (in place; the
    nested postProcessing structs are references in the bindings)."""
    if s.confidence_threshold is not None:
        cfg.setConfidenceThreshold(int(s.confidence_threshold))
    cfg.setMedianFilter(getattr(dai.MedianFilter, MEDIAN[s.median]))
    pp = cfg.postProcessing
    pp.speckleFilter.enable = bool(s.speckle)
    pp.spatialFilter.enable = bool(s.spatial)
    pp.temporalFilter.enable = bool(s.temporal)
    pp.thresholdFilter.minRange = int(s.min_depth_mm)
    pp.thresholdFilter.maxRange = int(s.max_depth_mm)
    for setting, filt, attr, cast in _OPTIONAL_FILTER_PARAMS:
        value = getattr(s, setting)
        if value is not None:         # None: keep the stereo preset's own value
            setattr(getattr(pp, filt), attr, cast(value))
    if s.temporal_persistency is not None:
        pp.temporalFilter.persistencyMode = getattr(
            dai.StereoDepthConfig.PostProcessing.TemporalFilter.PersistencyMode,
            s.temporal_persistency)


def exposure_middle(dai):
    """``dai.CameraExposureOffset.MIDDLE`` (None where this depthai has no exposure offsets)."""
    return getattr(getattr(dai, "CameraExposureOffset", None), "MIDDLE", None)


def frame_time_ns(msg, call: str, offset) -> tuple[int, bool]:
    """A frame's timestamp (``getTimestamp`` / ``getTimestampDevice``) in ns at the middle of
    its exposure where depthai offers it: (ns, True); else the plain stamp: (ns, False)."""
    fn = getattr(msg, call)
    if offset is not None:
        try:
            return td_to_ns(fn(offset)), True
        except TypeError:        # a binding without the exposure-offset overload
            pass
    return td_to_ns(fn()), False


class OakStream:
    """One OAK device running: two mono cameras -> StereoDepth -> host queue (+ optional colour).

    ``open()`` connects (``dai.Device(dai.DeviceInfo(id))``), builds and starts the pipeline;
    ``read(timeout_s)`` returns the next :class:`RawDepth` or None on timeout and raises
    :class:`DeviceLost` when the device is gone; ``close()`` stops everything. Output queues are
    non-blocking with ``queue_size`` slots: when the host falls behind depthai overwrites the
    oldest frames, which shows as a gap in the sequence numbers (the driver counts those).
    """

    def __init__(self, device_id: str | None, settings: StreamSettings, dai=None) -> None:
        self.device_id = device_id
        self.s = settings
        self.dai = dai or load_depthai()
        self.device = None
        self.pipeline = None
        self._q_depth = None
        self._q_color = None
        self._colors: list = []       # recent (t_device_ns, bgr, K, dist) colour frames
        self._color_calib: dict = {}  # (w, h) -> (K, dist) from the device calibration
        self._mid = exposure_middle(self.dai)
        self.mid_exposure = False     # whether frame stamps are at the middle of exposure
        self._calib_K: np.ndarray | None = None
        self._calib = None
        self.clock: ClockMap | None = None
        self.info: dict[str, Any] = {}

    # -- lifecycle --
    def open(self) -> "OakStream":
        dai = self.dai
        try:
            if self.device_id:
                self.device = dai.Device(dai.DeviceInfo(self.device_id))
            else:
                self.device = dai.Device()
        except Exception as e:
            what = f"OAK device {self.device_id!r}" if self.device_id else "an OAK device"
            raise DeviceNotFound(f"cannot open {what}: {first_line(e)}") from None
        try:
            self._build_and_start()
        except DeviceError:
            self.close()
            raise
        except Exception as e:
            self.close()
            raise DeviceError(f"OAK pipeline failed to start: {first_line(e)}") from None
        return self

    def _build_and_start(self) -> None:
        dai, s = self.dai, self.s
        sock = dai.CameraBoardSocket
        # One reconnection mechanism only (the driver's): depthai's own automatic reconnection
        # would leave the streams idle while it retries; with it off and strict mode on, a lost
        # device stops the pipeline at once and the queue read raises.
        _try(self.device, "setMaxReconnectionAttempts", 0)
        p = dai.Pipeline(self.device)
        self.pipeline = p
        _try(p, "setStopOnDeviceLoss", True)
        size = (int(s.width), int(s.height))
        left = p.create(dai.node.Camera).build(sock.CAM_B, sensorFps=float(s.fps))
        right = p.create(dai.node.Camera).build(sock.CAM_C, sensorFps=float(s.fps))
        stereo = p.create(dai.node.StereoDepth).build(
            left.requestOutput(size, fps=float(s.fps)),
            right.requestOutput(size, fps=float(s.fps)),
            presetMode=getattr(dai.node.StereoDepth.PresetMode, s.preset))
        stereo.setLeftRightCheck(bool(s.lr_check))
        stereo.setSubpixel(bool(s.subpixel))
        stereo.setExtendedDisparity(bool(s.extended_disparity))
        color_out = None
        if s.color or s.align_to_color:
            cam_a = p.create(dai.node.Camera).build(sock.CAM_A, sensorFps=float(s.fps))
            color_out = cam_a.requestOutput((int(s.color_width), int(s.color_height)),
                                            type=dai.ImgFrame.Type.BGR888i, fps=float(s.fps))
        if s.align_to_color:
            # depthai 3: the colour output linked to StereoDepth's inputAlignTo puts the depth
            # in the colour camera's view; the output size makes it pixel-for-pixel.
            color_out.link(stereo.inputAlignTo)
            stereo.setOutputSize(*s.depth_size)
            self._aligned_socket = sock.CAM_A
        else:
            # explicit, so the calibration fallback for intrinsics is well defined
            stereo.setDepthAlign(dai.StereoDepthConfig.AlgorithmControl.DepthAlign.RECTIFIED_RIGHT)
            self._aligned_socket = sock.CAM_C
        apply_stereo_config(dai, stereo.initialConfig, s)
        self._q_depth = stereo.depth.createOutputQueue(maxSize=int(s.queue_size), blocking=False)
        if s.color:
            self._q_color = color_out.createOutputQueue(maxSize=int(s.queue_size),
                                                        blocking=False)
        self._read_device_info()
        self.clock = ClockMap(dai)
        p.start()
        self._set_ir()

    def _set_ir(self) -> None:
        """IR dot projector / flood light (OAK Pro models); a device without an IR driver
        reports it in ``info['ir']`` (the setting is stored, nothing fails)."""
        s, dev = self.s, self.device
        if s.ir_dot_intensity is None and s.ir_flood_intensity is None:
            return
        try:
            drivers = list(dev.getIrDrivers())
        except Exception:
            drivers = []
        ir: dict[str, Any] = {"drivers": [str(d[0]) for d in drivers]}
        for key, call, value in (("dot", "setIrLaserDotProjectorIntensity", s.ir_dot_intensity),
                                 ("flood", "setIrFloodLightIntensity", s.ir_flood_intensity)):
            if value is None:
                continue
            try:
                ok = bool(getattr(dev, call)(float(value)))
            except Exception:
                ok = False
            why = "no IR driver" if not drivers else "refused"
            ir[key] = float(value) if ok else f"not set ({why})"
        self.info["ir"] = ir

    def _read_device_info(self) -> None:
        dev, dai = self.device, self.dai
        info: dict[str, Any] = {"depthai_version": depthai_version(dai)}
        for key, call in (("device_id", "getDeviceId"), ("product_name", "getProductName"),
                          ("device_name", "getDeviceName"), ("usb_speed", "getUsbSpeed"),
                          ("platform", "getPlatformAsString")):
            try:
                v = getattr(dev, call)()
                info[key] = _enum_name(v) if key == "usb_speed" else str(v)
            except Exception:
                info[key] = None
        try:
            info["connected_cameras"] = [_enum_name(c) for c in dev.getConnectedCameras()]
        except Exception:
            info["connected_cameras"] = None
        try:
            self._calib = dev.readCalibration()
        except Exception:
            self._calib = None
        info["calibration"] = self._calibration_info()
        self.info = info

    def _calibration_info(self) -> dict | None:
        c, dai, s = self._calib, self.dai, self.s
        if c is None:
            return None
        sock = dai.CameraBoardSocket
        out: dict[str, Any] = {}
        dw, dh = s.depth_size
        try:
            K = np.asarray(c.getCameraIntrinsics(self._aligned_socket, dw, dh), dtype=np.float64)
            self._calib_K = K
            out["depth_intrinsics"] = {"socket": _enum_name(self._aligned_socket),
                                       "width": dw, "height": dh, "K": K.tolist()}
        except Exception as e:
            out["depth_intrinsics_error"] = first_line(e)
        cams = {}
        for name in ("CAM_A", "CAM_B", "CAM_C"):
            sk = getattr(sock, name)
            try:
                cams[name] = {"K_native": np.asarray(c.getCameraIntrinsics(sk)).tolist(),
                              "distortion": list(map(float, c.getDistortionCoefficients(sk)))}
            except Exception:
                continue
        out["cameras"] = cams
        extr = {}
        for a, b in (("CAM_B", "CAM_C"), ("CAM_C", "CAM_A"), ("CAM_B", "CAM_A")):
            try:
                # 4x4, translation in centimetres (depthai's default unit), src -> dst
                extr[f"{a}->{b}"] = np.asarray(
                    c.getCameraExtrinsics(getattr(sock, a), getattr(sock, b))).tolist()
            except Exception:
                continue
        out["extrinsics_cm"] = extr
        try:
            out["baseline_cm"] = float(c.getBaselineDistance())
        except Exception:
            pass
        return out

    def close(self) -> None:
        p, d = self.pipeline, self.device
        self.pipeline = self.device = self._q_depth = self._q_color = None
        for obj, call in ((p, "stop"), (d, "close")):
            if obj is None:
                continue
            try:
                getattr(obj, call)()
            except Exception:
                pass

    # -- frames --
    def is_running(self) -> bool:
        p = self.pipeline
        try:
            return p is not None and bool(p.isRunning())
        except Exception:
            return False

    def read(self, timeout_s: float = 0.2) -> RawDepth | None:
        """Next depth frame, None if none arrived within ``timeout_s``; DeviceLost if gone."""
        q = self._q_depth
        if q is None:
            raise DeviceLost("OAK stream is closed")
        try:
            msg = q.get(timedelta(seconds=timeout_s))
        except Exception as e:
            raise DeviceLost(f"OAK device {self.device_id or ''} lost: {first_line(e)}".replace(
                "  ", " ")) from None
        if msg is None:
            if not self.is_running():
                raise DeviceLost(f"OAK device {self.device_id or ''} stopped".replace("  ", " "))
            return None
        self._drain_color()
        return self._convert(msg)

    def _drain_color(self) -> None:
        q = self._q_color
        if q is None:
            return
        try:
            while True:
                m = q.tryGet()
                if m is None:
                    break
                img = np.asarray(m.getCvFrame())
                K, dist = self._color_intrinsics(m, img.shape[1], img.shape[0])
                t, _ = frame_time_ns(m, "getTimestampDevice", self._mid)
                self._colors.append((t, img, K, dist))
        except Exception:
            return
        del self._colors[:-8]

    def _color_intrinsics(self, m, w: int, h: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The colour frame's own intrinsics and distortion: from its ImgTransformation when
        valid, else the colour camera's (CAM_A) calibration at this size."""
        try:
            tr = m.getTransformation()
            if tr is not None and tr.isValid():
                tw, th = tr.getSize()
                if (int(tw), int(th)) == (w, h):
                    K = np.asarray(tr.getIntrinsicMatrix(), dtype=np.float64)
                    dist = np.asarray(tr.getDistortionCoefficients(), dtype=np.float64)
                    return K, dist
        except Exception:
            pass
        key = (w, h)
        if key not in self._color_calib:
            K = dist = None
            c, sock = self._calib, self.dai.CameraBoardSocket
            if c is not None:
                try:
                    K = np.asarray(c.getCameraIntrinsics(sock.CAM_A, w, h), dtype=np.float64)
                    dist = np.asarray(c.getDistortionCoefficients(sock.CAM_A), dtype=np.float64)
                except Exception:
                    K = dist = None
            self._color_calib[key] = (K, dist)
        return self._color_calib[key]

    def _convert(self, msg) -> RawDepth:
        depth = np.asarray(msg.getFrame())
        if depth.dtype != np.uint16:
            depth = depth.astype(np.uint16)
        h, w = depth.shape[:2]
        K, src = None, "frame"
        try:
            tr = msg.getTransformation()
            if tr is not None and tr.isValid():
                K = np.asarray(tr.getIntrinsicMatrix(), dtype=np.float64)
                tw, th = tr.getSize()
                if (int(tw), int(th)) != (w, h):
                    K = None
        except Exception:
            K = None
        if K is None:
            src = "calibration"
            K = self._fallback_K(w, h)
        # both stamps at the middle of the exposure where depthai offers it
        t_dev, _ = frame_time_ns(msg, "getTimestampDevice", self._mid)
        t_host, self.mid_exposure = frame_time_ns(msg, "getTimestamp", self._mid)
        t_host += self.clock.offset_ns
        color = self._match_color(t_dev)
        return RawDepth(depth=depth, K=K, width=w, height=h, t_host_ns=t_host,
                        t_device_ns=t_dev, seq=int(msg.getSequenceNum()),
                        intrinsics_source=src, color=None if color is None else color[1],
                        color_K=None if color is None else color[2],
                        color_dist=None if color is None else color[3])

    def _fallback_K(self, w: int, h: int) -> np.ndarray:
        K = self._calib_K
        if K is None:
            raise DeviceError("OAK frame has no intrinsics and the device has no calibration")
        dw, dh = self.s.depth_size
        if (w, h) != (dw, dh):
            K = K.copy()
            K[0] *= w / dw
            K[1] *= h / dh
        return K

    def _match_color(self, t_dev: int) -> tuple | None:
        """The (t, bgr, K, dist) colour frame nearest ``t_dev``, within half a frame period."""
        if not self._colors:
            return None
        tol = int(0.5e9 / max(self.s.fps, 1.0))
        best = min(self._colors, key=lambda c: abs(c[0] - t_dev))
        return best if abs(best[0] - t_dev) <= tol else None


def _try(obj, method: str, *args) -> bool:
    """Call an optional method (absent in some depthai 3.x releases); True if it ran."""
    fn = getattr(obj, method, None)
    if fn is None:
        return False
    try:
        fn(*args)
        return True
    except Exception:
        return False


