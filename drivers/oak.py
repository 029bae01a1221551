"""Luxonis OAK stereo depth camera as a StreamDevice of :class:`~drivers.camera.DepthFrame`.

``OakCamera(OakConfig(device_id=...))`` (or the shorthand ``OakCamera(device_id=..., config=...)``):
``open()`` finds the device (by id; the
first available one when no id is given), builds the depthai pipeline and starts it; a reader
thread turns every depth message into a ``DepthFrame`` (uint16 mm, per-frame intrinsics,
host and device timestamps, sequence number) and publishes it.

Drops: depthai's host queues are non-blocking and overwrite their oldest frame when the host
falls behind, silently. The driver compares consecutive device sequence numbers: every gap adds
the number of missing frames to ``counters.gaps`` and logs a ``("drop", detail)`` event, which the
recorder stores as a session event. (``counters.dropped`` counts frames dropped later, from this
object's own queue, when *its* consumer falls behind.)

Device loss (unplug, USB error, no frame for ``stall_timeout_s``): with ``reconnect`` (the
default) the state becomes RECONNECTING, a ``lost`` event is logged and the device is reopened
every ``reconnect_interval_s`` until it is back (``reconnect`` event) or the camera is stopped;
without it the state becomes LOST and ``read()`` raises DeviceLost. Nothing blocks forever: reads
time out every 0.2 s. Output ``seq`` stays monotonic across reconnects (the device restarts its
numbering; the driver re-bases it).

All depthai calls are in :mod:`drivers.depthai_adapter`; see it for the telemetry settings and
the timestamp mapping.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from .camera import DepthFrame, Intrinsics
from .device import Counters, DeviceError, DeviceLost, DeviceNotFound, StreamDevice, make_config
from .errors import first_line

# Stereo presets of depthai 3.x (dai.node.StereoDepth.PresetMode), checked without importing it.
PRESETS = ("DEFAULT", "FAST_ACCURACY", "FAST_DENSITY", "HIGH_DETAIL", "ROBOTICS", "DENSITY",
           "ACCURACY", "FACE")
MEDIANS = ("off", "3x3", "5x5", "7x7")
# Output sizes the OAK stereo pair (OV9282 / OV7251 class sensors) supports at full FOV.
RESOLUTIONS = ((640, 400), (640, 480), (1280, 720), (1280, 800))


@dataclass
class OakConfig:
    """OAK driver settings (stored verbatim in the session metadata).

    Defaults are tuned for close-range hand work at 0.2-1.2 m: extended disparity (halves the
    minimum depth, ~0.2 m at 640x400 on a 7.5 cm baseline), subpixel (~1 mm depth steps at
    0.5 m instead of ~7 mm), left-right check (removes occlusion errors at finger edges),
    3x3 median + speckle + spatial filters, temporal filter off (it smears moving hands), and a
    threshold filter keeping 150-1500 mm.
    """

    device_id: str | None = None
    width: int = 640
    height: int = 400
    fps: float = 30.0
    preset: str = "DEFAULT"
    lr_check: bool = True
    subpixel: bool = True
    extended_disparity: bool = True
    confidence_threshold: int | None = None   # 0..255; None keeps the preset's value
    median: str = "3x3"                       # off | 3x3 | 5x5 | 7x7
    speckle_filter: bool = True
    spatial_filter: bool = True
    temporal_filter: bool = False
    min_depth_mm: int = 150                   # threshold filter (device side)
    max_depth_mm: int = 1500
    align_to_color: bool = False              # depth in the colour camera's view (CAM_A)
    color: bool = False                       # also stream colour (BGR), attached to frames
    color_width: int = 640
    color_height: int = 400
    device_queue_size: int = 4                # depthai host queue; overwrites when full
    queue_size: int = 64                      # this driver's frame queue
    reconnect: bool = True
    reconnect_interval_s: float = 1.0
    stall_timeout_s: float = 5.0              # no frame this long while streaming = lost
    discovery_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if (int(self.width), int(self.height)) not in RESOLUTIONS:
            raise ValueError(f"OAK resolution {self.width}x{self.height} not supported; use one "
                             f"of {', '.join(f'{w}x{h}' for w, h in RESOLUTIONS)}")
        if not (0 < float(self.fps) <= 120):
            raise ValueError(f"OAK fps must be in (0, 120], got {self.fps}")
        if self.preset not in PRESETS:
            raise ValueError(f"unknown stereo preset {self.preset!r}; one of {', '.join(PRESETS)}")
        if self.median not in MEDIANS:
            raise ValueError(f"median must be one of {', '.join(MEDIANS)}, got {self.median!r}")
        if self.confidence_threshold is not None and not 0 <= int(self.confidence_threshold) <= 255:
            raise ValueError("confidence_threshold must be 0..255")
        if not 0 <= int(self.min_depth_mm) < int(self.max_depth_mm) <= 65535:
            raise ValueError(f"need 0 <= min_depth_mm < max_depth_mm <= 65535, got "
                             f"{self.min_depth_mm}, {self.max_depth_mm}")
        if int(self.device_queue_size) < 1 or int(self.queue_size) < 1:
            raise ValueError("queue sizes must be >= 1")
        if self.device_id is not None and (not isinstance(self.device_id, str)
                                           or not self.device_id.strip()):
            raise ValueError(f"OAK device_id must be a non-empty string or None, got "
                             f"{self.device_id!r}")
        if min(int(self.color_width), int(self.color_height)) < 1:
            raise ValueError(f"OAK colour size must be positive, got "
                             f"{self.color_width}x{self.color_height}")
        for name in ("reconnect_interval_s", "stall_timeout_s", "discovery_timeout_s"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"OAK {name} must be > 0 s, got {getattr(self, name)!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "OakConfig":
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

    def stream_settings(self):
        from .depthai_adapter import StreamSettings

        return StreamSettings(
            width=int(self.width), height=int(self.height), fps=float(self.fps),
            preset=self.preset, lr_check=self.lr_check, subpixel=self.subpixel,
            extended_disparity=self.extended_disparity,
            confidence_threshold=self.confidence_threshold, median=self.median,
            speckle=self.speckle_filter, spatial=self.spatial_filter,
            temporal=self.temporal_filter, min_depth_mm=int(self.min_depth_mm),
            max_depth_mm=int(self.max_depth_mm), align_to_color=self.align_to_color,
            color=self.color, color_width=int(self.color_width),
            color_height=int(self.color_height), queue_size=int(self.device_queue_size))


@dataclass
class OakCounters(Counters):
    gaps: int = 0          # frames missing from the device sequence (queue overwrite, device drop)
    gap_events: int = 0    # number of gaps (one event each)
    stalls: int = 0        # stall timeouts (treated as a lost device)


def _format_found(found: list[dict]) -> str:
    if not found:
        return "none found"
    return "found: " + ", ".join(
        f"{d['id']}" + (f" ({d['name']}, {d['state']})" if d.get("name") else f" ({d['state']})")
        for d in found)


class OakCamera(StreamDevice[DepthFrame]):
    """An OAK stereo camera built from ``config`` (an OakConfig; default settings when None).
    ``device_id`` overrides the config's; ``dai`` (tests only) replaces the depthai module."""

    kind = "oak"

    def __init__(self, config: OakConfig | None = None, *, device_id: str | None = None,
                 dai=None) -> None:
        cfg = make_config(OakConfig, config, {} if device_id is None else
                          {"device_id": str(device_id)})
        super().__init__(cfg.queue_size)
        self.config = cfg
        self._dai = dai
        self._stream = None
        self._bound_id: str | None = cfg.device_id   # the id in use (kept across reconnects)
        self._last_dev_seq: int | None = None
        self._seq_base = 0
        self._last_out_seq = -1
        self._last_frame_t = 0.0
        self._intr_cache: tuple[tuple, Intrinsics] | None = None
        self.device_info: dict[str, Any] = {}
        self.last_intrinsics: Intrinsics | None = None
        self.intrinsics_source: str | None = None

    def _make_counters(self) -> OakCounters:
        return OakCounters()

    def __str__(self) -> str:
        return f"oak({self._bound_id or 'first found'})"

    @property
    def device_id(self) -> str | None:
        return self._bound_id

    # ---- discovery ------------------------------------------------------------------------
    @staticmethod
    def discover(timeout_s: float = 5.0, dai=None) -> list[dict]:
        """Attached OAK devices (dicts with id, name, state, protocol, platform), without
        opening them; [] when none is attached."""
        from .depthai_adapter import list_devices

        return list_devices(timeout_s, dai=dai)

    def _find(self) -> str:
        """The device id to open; DeviceNotFound (listing what was found) if absent."""
        found = self.discover(self.config.discovery_timeout_s, dai=self._dai)
        want = self._bound_id
        if want:
            for d in found:
                if want in (d["id"], d.get("name")):
                    return d["id"]
            raise DeviceNotFound(f"no OAK device {want!r} ({_format_found(found)})")
        if not found:
            raise DeviceNotFound("no OAK device found (check the USB cable / PoE network; "
                                 "'capture devices' lists what is attached)")
        return found[0]["id"]

    # ---- lifecycle ------------------------------------------------------------------------
    def _connect(self):
        from .depthai_adapter import OakStream

        dev_id = self._find()
        stream = OakStream(dev_id, self.config.stream_settings(), dai=self._dai).open()
        self._bound_id = dev_id
        self.device_info = dict(stream.info)
        self._last_dev_seq = None
        self._last_frame_t = time.monotonic()
        return stream

    def _open(self) -> None:
        self._stream = self._connect()

    def _close(self) -> None:
        s, self._stream = self._stream, None
        if s is not None:
            s.close()

    def _run(self) -> None:
        cfg = self.config
        while not self._stop.is_set():
            try:
                stream = self._stream
                if stream is None:
                    raise DeviceLost("OAK stream closed")
                raw = stream.read(0.2)
                if raw is None:
                    if time.monotonic() - self._last_frame_t > cfg.stall_timeout_s:
                        self.counters.stalls += 1
                        raise DeviceLost(f"no depth frame for {cfg.stall_timeout_s:.1f} s")
                    continue
            except DeviceError as e:
                if self._stop.is_set():
                    return
                self.counters.read_errors += 1
                if not self._handle_loss(e):
                    return
                continue
            self._ingest(raw)

    def _ingest(self, raw) -> None:
        self._last_frame_t = time.monotonic()
        last = self._last_dev_seq
        if last is not None:
            d = raw.seq - last
            if d > 1:
                missing = d - 1
                self.counters.gaps += missing
                self.counters.gap_events += 1
                self.log_event("drop", f"oak seq {last}->{raw.seq}: {missing} frame(s) missing "
                                       f"(host fell behind or device dropped)")
            elif d <= 0:
                self.log_event("seq_reset", f"oak seq went {last}->{raw.seq}")
        if last is None or raw.seq <= last:
            # first frame of a connection: continue our numbering after the last output
            self._seq_base = self._last_out_seq + 1 - raw.seq
        self._last_dev_seq = raw.seq
        seq = raw.seq + self._seq_base
        self._last_out_seq = seq
        intr = self._intrinsics(raw.K, raw.width, raw.height)
        self.intrinsics_source = raw.intrinsics_source
        self._publish(DepthFrame(depth=raw.depth, intrinsics=intr, t_host_ns=int(raw.t_host_ns),
                                 t_device_ns=int(raw.t_device_ns), seq=int(seq), color=raw.color))

    def _intrinsics(self, K: np.ndarray, w: int, h: int) -> Intrinsics:
        key = (w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
        c = self._intr_cache
        if c is None or c[0] != key:
            self._intr_cache = c = (key, Intrinsics.from_matrix(K, w, h))
            self.last_intrinsics = c[1]
        return c[1]

    def _handle_loss(self, exc: BaseException) -> bool:
        """After a read error: reconnect (True) or fail (False)."""
        msg = first_line(exc)
        if not msg.lower().startswith("oak"):
            msg = f"OAK {self._bound_id or ''}: {msg}".replace("  ", " ")
        self._close()
        if not self.config.reconnect:
            self._fail(DeviceLost(msg))
            return False
        self.log_event("lost", msg)
        stream = self._reconnect(self._connect, self.config.reconnect_interval_s,
                                 f"OAK {self._bound_id}")
        if stream is None:
            return False
        self._stream = stream
        return True

    # ---- metadata -------------------------------------------------------------------------
    def describe(self) -> dict:
        """Session metadata: config, serial (device id), product, depthai version, calibration
        intrinsics / extrinsics, the intrinsics of the last frame and the clock offset."""
        from .depthai_adapter import depthai_version

        info = dict(self.device_info)
        s = self._stream
        return {
            "kind": self.kind,
            "device_id": self._bound_id,
            "serial": info.get("device_id") or self._bound_id,
            "product_name": info.get("product_name"),
            "device_name": info.get("device_name"),
            "usb_speed": info.get("usb_speed"),
            "connected_cameras": info.get("connected_cameras"),
            "depthai_version": info.get("depthai_version") or depthai_version(self._dai),
            "config": self.config.to_dict(),
            "calibration": info.get("calibration"),
            "frame_intrinsics": self.last_intrinsics.to_dict() if self.last_intrinsics else None,
            "intrinsics_source": self.intrinsics_source,
            "clock_offset_ns": s.clock.offset_ns if s is not None and s.clock else None,
            "timestamps": "t_host_ns: ImgFrame.getTimestamp() (depthai host-synced steady clock)"
                          " + clock_offset_ns -> time.monotonic_ns(); t_device_ns: "
                          "getTimestampDevice()",
        }

