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

import math
import time
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from .camera import DepthFrame, Intrinsics
from .device import (Counters, DeviceError, DeviceLost, DeviceNotFound, StreamDevice, frames_missed,
                     make_config)
from .errors import first_line

# Stereo presets of depthai 3.x (dai.node.StereoDepth.PresetMode), checked without importing it
# (tests/test_oak_adapter.py checks every name against the installed depthai).
PRESETS = ("DEFAULT", "FAST_ACCURACY", "FAST_DENSITY", "HIGH_DETAIL", "ROBOTICS", "DENSITY",
           "ACCURACY", "FACE")
MEDIANS = ("off", "3x3", "5x5", "7x7")
# dai.StereoDepthConfig.PostProcessing.TemporalFilter.PersistencyMode
PERSISTENCY = ("PERSISTENCY_OFF", "VALID_8_OUT_OF_8", "VALID_2_IN_LAST_3", "VALID_2_IN_LAST_4",
               "VALID_2_OUT_OF_8", "VALID_1_IN_LAST_2", "VALID_1_IN_LAST_5", "VALID_1_IN_LAST_8",
               "PERSISTENCY_INDEFINITELY")
# Output sizes the OAK stereo pair (OV9282 / OV7251 class sensors) supports at full FOV.
RESOLUTIONS = ((640, 400), (640, 480), (1280, 720), (1280, 800))


# ---- field metadata: the one description of every setting (CLI flags and GUI controls) ----------
def _setting(default, kind: str, help: str, *, flag: str | None = None, choices=None,
             min=None, max=None, min_open: bool = False, unit: str = "",
             unset: str = "the preset's"):
    """A user-facing OAK setting: ``kind`` bool | int | float | choice; ``flag`` the option
    name after ``--oak-`` (default: the field name with dashes); None defaults mean "keep the
    stereo preset's value"."""
    return field(default=default, metadata={
        "kind": kind, "help": help, "flag": flag, "choices": choices, "min": min, "max": max,
        "min_open": min_open, "unit": unit, "unset": unset})


def _internal(default):
    return field(default=default, metadata={"kind": None})


# Size pairs shown as one WxH option: (option after --oak-, width field, height field, help).
SIZE_SETTINGS = (
    ("resolution", "width", "height",
     "depth (mono pair) resolution WxH: " + ", ".join(f"{w}x{h}" for w, h in RESOLUTIONS)),
    ("color-resolution", "color_width", "color_height",
     "colour output size WxH (also the depth size with --oak-align-to-color)"),
)


@dataclass
class OakConfig:
    """OAK driver settings (stored verbatim in the session metadata).

    This dataclass is the one definition of the camera's settings: every user-facing field
    carries metadata (kind, help, choices, bounds) from which ``add_oak_arguments`` builds the
    ``--oak-*`` command-line flags and the app builds its camera controls.

    Defaults are tuned for close-range hand work at 0.2-1.2 m: extended disparity (halves the
    minimum depth, ~0.2 m at 640x400 on a 7.5 cm baseline), subpixel (~1 mm depth steps at
    0.5 m instead of ~7 mm), left-right check (removes occlusion errors at finger edges),
    3x3 median + speckle + spatial filters, temporal filter off (it smears moving hands), and a
    threshold filter keeping 150-1500 mm. Filter parameters left at None keep the stereo
    preset's values.
    """

    device_id: str | None = _internal(None)
    width: int = _internal(640)
    height: int = _internal(400)
    fps: float = _setting(30.0, "float", "frame rate of the cameras", min=0, max=120,
                          min_open=True, unit="fps")
    preset: str = _setting("DEFAULT", "choice", "stereo preset (depthai PresetMode)",
                           choices=PRESETS)
    lr_check: bool = _setting(True, "bool", "left-right consistency check")
    subpixel: bool = _setting(True, "bool", "subpixel disparity (finer depth steps)")
    extended_disparity: bool = _setting(True, "bool",
                                        "extended disparity (halves the minimum depth)")
    confidence_threshold: int | None = _setting(
        None, "int", "disparity confidence threshold 0-255",
        flag="confidence", min=0, max=255)
    median: str = _setting("3x3", "choice", "median filter kernel", choices=MEDIANS)
    speckle_filter: bool = _setting(True, "bool", "speckle filter", flag="speckle")
    speckle_range: int | None = _setting(None, "int", "speckle filter search range",
                                         min=0, max=255)
    spatial_filter: bool = _setting(True, "bool", "spatial (edge-preserving) filter",
                                    flag="spatial")
    spatial_alpha: float | None = _setting(None, "float", "spatial filter alpha 0-1",
                                           min=0, max=1)
    spatial_delta: int | None = _setting(None, "int", "spatial filter step delta (0: auto)",
                                         min=0, max=255)
    spatial_hole_filling_radius: int | None = _setting(
        None, "int", "spatial filter hole-filling radius, pixels", flag="spatial-radius",
        min=0, max=255)
    spatial_iterations: int | None = _setting(None, "int", "spatial filter iterations",
                                              min=1, max=8)
    temporal_filter: bool = _setting(False, "bool", "temporal filter (smears moving hands)",
                                     flag="temporal")
    temporal_alpha: float | None = _setting(None, "float", "temporal filter alpha 0-1",
                                            min=0, max=1)
    temporal_persistency: str | None = _setting(None, "choice", "temporal filter persistency",
                                                choices=PERSISTENCY)
    decimation_factor: int | None = _setting(
        None, "int", "decimation factor 1-4 (divides the depth size)", flag="decimation",
        min=1, max=4)
    min_depth_mm: int = _setting(150, "int", "nearest depth kept (threshold filter)",
                                 flag="min-depth", min=0, max=65535, unit="mm")
    max_depth_mm: int = _setting(1500, "int", "farthest depth kept (threshold filter)",
                                 flag="max-depth", min=0, max=65535, unit="mm")
    ir_dot_intensity: float | None = _setting(
        None, "float", "IR dot projector intensity 0-1 on Pro models (0: off)", flag="ir-dot",
        min=0, max=1, unset="left as the device starts (off)")
    ir_flood_intensity: float | None = _setting(
        None, "float", "IR flood light intensity 0-1 on Pro models (0: off)", flag="ir-flood",
        min=0, max=1, unset="left as the device starts (off)")
    color: bool = _setting(False, "bool", "also stream colour (BGR) with its own intrinsics")
    align_to_color: bool = _setting(
        False, "bool", "depth aligned to the colour camera (depthai inputAlignTo)")
    color_width: int = _internal(640)
    color_height: int = _internal(400)
    device_queue_size: int = _internal(4)     # depthai host queue; overwrites when full
    queue_size: int = _internal(64)           # this driver's frame queue
    reconnect: bool = _internal(True)
    reconnect_interval_s: float = _internal(1.0)
    stall_timeout_s: float = _internal(5.0)   # no frame this long while streaming = lost
    discovery_timeout_s: float = _internal(5.0)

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
        for f in fields(self):           # every setting against its own metadata
            _check_setting(f, getattr(self, f.name))
        if not 0 <= int(self.min_depth_mm) < int(self.max_depth_mm) <= 65535:
            raise ValueError(f"need 0 <= min_depth_mm < max_depth_mm <= 65535, got "
                             f"{self.min_depth_mm}, {self.max_depth_mm}")
        if int(self.device_queue_size) < 1 or int(self.queue_size) < 1:
            raise ValueError("queue sizes must be >= 1")
        if self.device_id is not None and (not isinstance(self.device_id, str)
                                           or not self.device_id.strip()):
            raise ValueError(f"OAK device_id must be a non-empty string or None, got "
                             f"{self.device_id!r}")
        cw, ch = int(self.color_width), int(self.color_height)
        if not (1 <= cw <= 4056 and 1 <= ch <= 3040):
            raise ValueError(f"OAK colour size must be within 1x1 .. 4056x3040, got {cw}x{ch}")
        if self.align_to_color and cw % 16:
            raise ValueError(f"OAK depth aligned to colour needs a colour width that is a "
                             f"multiple of 16, got {cw}")
        for name in ("reconnect_interval_s", "stall_timeout_s", "discovery_timeout_s"):
            v = float(getattr(self, name))
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"OAK {name} must be > 0 s, got {getattr(self, name)!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "OakConfig":
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

    @property
    def depth_size(self) -> tuple[int, int]:
        """The depth image's size before decimation: the colour size when aligned to colour."""
        if self.align_to_color:
            return int(self.color_width), int(self.color_height)
        return int(self.width), int(self.height)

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
            color_height=int(self.color_height), queue_size=int(self.device_queue_size),
            speckle_range=self.speckle_range, spatial_alpha=self.spatial_alpha,
            spatial_delta=self.spatial_delta,
            spatial_hole_filling_radius=self.spatial_hole_filling_radius,
            spatial_iterations=self.spatial_iterations, temporal_alpha=self.temporal_alpha,
            temporal_persistency=self.temporal_persistency,
            decimation_factor=self.decimation_factor, ir_dot_intensity=self.ir_dot_intensity,
            ir_flood_intensity=self.ir_flood_intensity)


def _check_setting(f, value) -> None:
    """One field's value against its metadata (kind, choices, bounds); one-line ValueError."""
    md = f.metadata
    kind = md.get("kind")
    if kind is None or (value is None and f.default is None):
        return
    name = f"OAK {f.name}"
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return
    if kind == "choice":
        if value not in md["choices"]:
            raise ValueError(f"{name} must be one of {', '.join(md['choices'])}, got {value!r}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if kind == "int" and value != int(value):
        raise ValueError(f"{name} must be a whole number, got {value!r}")
    lo, hi = md.get("min"), md.get("max")
    if (not math.isfinite(value) or (lo is not None and (value < lo or (md["min_open"]
                                                                          and value == lo)))
            or (hi is not None and value > hi)):
        bounds = " and ".join(b for b in (
            None if lo is None else f"{'>' if md['min_open'] else '>='} {lo:g}",
            None if hi is None else f"<= {hi:g}") if b)
        raise ValueError(f"{name} must be a finite number {bounds}, got {value!r}")


# ---- the command-line flags, generated from OakConfig's metadata -------------------------------
OAK_FLAG_PREFIX = "oak-"


def oak_settings_fields() -> list:
    """The user-facing fields of OakConfig (those with a kind), in declaration order."""
    return [f for f in fields(OakConfig) if f.metadata.get("kind")]


def flag_name(f) -> str:
    return f.metadata.get("flag") or f.name.replace("_", "-")


def _size_type(text: str) -> tuple[int, int]:
    import argparse

    try:
        w, h = (int(x, 10) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH (e.g. 640x400), got {text!r}") from None
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"expected a positive WxH, got {text!r}")
    return w, h


def add_oak_arguments(parser, aliases: tuple[str, ...] = ()):
    """Add the ``--oak-*`` flags (one per OakConfig setting, from its metadata) to ``parser``
    in an "OAK camera" group; ``aliases``: option names (after ``--oak-``) that also get an
    unprefixed spelling (``--fps`` beside ``--oak-fps``). Every flag defaults to "not given",
    so ``oak_config_overrides`` returns only what the user set. Numbers use the checked types
    of ``capture.args`` semantics (finite, bounded)."""
    import argparse

    group = parser.add_argument_group(
        "OAK camera", "settings of an OAK camera (oak / oak:ID); defaults in docs/oak-camera.md")

    def names(flag: str) -> list[str]:
        return [f"--{OAK_FLAG_PREFIX}{flag}"] + ([f"--{flag}"] if flag in aliases else [])

    defaults = OakConfig()
    for flag, wf, hf, help_text in SIZE_SETTINGS:
        group.add_argument(*names(flag), dest=f"oak_{wf}_{hf}", type=_size_type,
                           metavar="WxH", default=None,
                           help=f"{help_text} (default {getattr(defaults, wf)}x"
                                f"{getattr(defaults, hf)})")
    for f in oak_settings_fields():
        md, flag = f.metadata, flag_name(f)
        default = getattr(defaults, f.name)
        shown = md["unset"] if default is None else default
        kw = dict(dest=f"oak_{f.name}", default=None)
        if md["kind"] == "bool":
            group.add_argument(*names(flag), action=argparse.BooleanOptionalAction,
                               help=f"{md['help']} (default {'on' if default else 'off'})", **kw)
            continue
        if md["kind"] == "choice":
            kw.update(choices=md["choices"], metavar="|".join(md["choices"])
                      if len(md["choices"]) <= 4 else "NAME")
            help_text = md["help"] + ("" if len(md["choices"]) <= 4
                                      else f": {', '.join(md['choices'])}")
        else:
            kw.update(type=_number_type(md, md["kind"] == "int"),
                      metavar=md["unit"].upper() or ("N" if md["kind"] == "int" else "X"))
            help_text = md["help"]
        group.add_argument(*names(flag), help=f"{help_text} (default {shown})", **kw)
    return group


def _number_type(md: dict, whole: bool):
    """capture.args-style checked numbers (finite, within the field's bounds). The type is
    built here, not imported from capture/ (drivers sit below it): same behaviour, same
    messages."""
    import argparse

    lo, hi, lo_open, unit = md.get("min"), md.get("max"), md.get("min_open", False), md["unit"]
    u = f" {unit}" if unit else ""
    parts = ([f"{'>' if lo_open else '>='} {lo:g}{u}"] if lo is not None else []) + \
            ([f"<= {hi:g}{u}"] if hi is not None else [])
    want = ("a whole number" if whole else "a finite number") + \
        (" " + " and ".join(parts) if parts else "")

    def parse(text: str):
        try:
            v = int(text, 10) if whole else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if (not math.isfinite(v) or (lo is not None and (v < lo or (lo_open and v == lo)))
                or (hi is not None and v > hi)):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return v

    parse.__name__ = "integer" if whole else "number"
    return parse


def oak_config_overrides(args) -> dict:
    """The OakConfig fields the ``--oak-*`` flags of ``args`` set (only those given)."""
    out: dict[str, Any] = {}
    for _flag, wf, hf, _help in SIZE_SETTINGS:
        v = getattr(args, f"oak_{wf}_{hf}", None)
        if v is not None:
            out[wf], out[hf] = v
    for f in oak_settings_fields():
        v = getattr(args, f"oak_{f.name}", None)
        if v is not None:
            out[f.name] = v
    return out


def is_oak_spec(spec: str | None) -> bool:
    s = (spec or "").strip()
    return s == "oak" or s.startswith("oak:")


def oak_settings_for(spec: str | None, overrides: dict) -> dict:
    """``overrides`` for a camera spec: as given for an OAK (``oak`` / ``oak:ID``), {} when
    there are none; a one-line ValueError when OAK settings are given for another camera."""
    if not overrides or is_oak_spec(spec):
        return dict(overrides)
    given = ", ".join(sorted(overrides))
    raise ValueError(f"OAK settings ({given}) given, but the camera is "
                     f"{(spec or 'none').strip() or 'none'!r}, not an OAK (oak or oak:ID)")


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
    ``device_id`` and other OakConfig fields as keywords override the config's; ``dai`` (tests
    only) replaces the depthai module."""

    kind = "oak"

    def __init__(self, config: OakConfig | None = None, *, device_id: str | None = None,
                 dai=None, **settings) -> None:
        cfg = make_config(OakConfig, config, settings if device_id is None else
                          {**settings, "device_id": str(device_id)})
        super().__init__(cfg.queue_size)
        self.config = cfg
        self._dai = dai
        self._stream = None
        self._bound_id: str | None = cfg.device_id   # the id in use (kept across reconnects)
        self._last_dev_seq: int | None = None
        self._seq_base = 0
        self._last_out_seq = -1
        self._last_frame_t = 0.0
        self._last_t_host_ns: int | None = None
        self._gap_from_ns: int | None = None   # last stamp before a loss, until the next frame
        self._intr_cache: tuple[tuple, Intrinsics] | None = None
        self._color_intr_cache: tuple[tuple, Intrinsics] | None = None
        self.last_color_intrinsics: Intrinsics | None = None
        self.mid_exposure: bool | None = None   # stamps at mid-exposure (None: no frame yet)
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
                        self._last_t_host_ns = None   # a silent camera: no frame to miss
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
            if self._gap_from_ns is not None:
                # The hardware restarts its numbers with each pipeline, so what the reconnect
                # cost is estimated from the time between the frames and the frame period.
                n = frames_missed(self._gap_from_ns, int(raw.t_host_ns), 1e9 / float(self.config.fps))
                self._gap_from_ns = None
                if n:
                    self.counters.frames_disconnected += n
                    self.log_event("note", f"oak: ~{n} frames missed while disconnected")
        self._last_t_host_ns = int(raw.t_host_ns)
        self._last_dev_seq = raw.seq
        seq = raw.seq + self._seq_base
        self._last_out_seq = seq
        intr = self._intrinsics(raw.K, raw.width, raw.height)
        self.mid_exposure = bool(getattr(self._stream, "mid_exposure", False))
        self.intrinsics_source = raw.intrinsics_source
        color_intr = None
        color = getattr(raw, "color", None)
        if color is not None and getattr(raw, "color_K", None) is not None:
            color_intr = self._color_intrinsics(raw.color_K, color.shape[1], color.shape[0])
        dist = getattr(raw, "color_dist", None) if color is not None else None
        self._publish(DepthFrame(depth=raw.depth, intrinsics=intr, t_host_ns=int(raw.t_host_ns),
                                 t_device_ns=int(raw.t_device_ns), seq=int(seq), color=color,
                                 color_intrinsics=color_intr,
                                 color_distortion=None if dist is None else np.asarray(dist)))

    def _intrinsics(self, K: np.ndarray, w: int, h: int) -> Intrinsics:
        key = (w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
        c = self._intr_cache
        if c is None or c[0] != key:
            self._intr_cache = c = (key, Intrinsics.from_matrix(K, w, h))
            self.last_intrinsics = c[1]
        return c[1]

    def _color_intrinsics(self, K: np.ndarray, w: int, h: int) -> Intrinsics:
        key = (w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
        c = self._color_intr_cache
        if c is None or c[0] != key:
            self._color_intr_cache = c = (key, Intrinsics.from_matrix(K, w, h))
            self.last_color_intrinsics = c[1]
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
        if self._last_t_host_ns is not None and self._gap_from_ns is None:
            self._gap_from_ns = self._last_t_host_ns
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
            "color_intrinsics": (self.last_color_intrinsics.to_dict()
                                 if self.last_color_intrinsics else None),
            "intrinsics_source": self.intrinsics_source,
            "ir": info.get("ir"),
            "clock_offset_ns": s.clock.offset_ns if s is not None and s.clock else None,
            "timestamps": ("t_host_ns: ImgFrame.getTimestamp(CameraExposureOffset.MIDDLE), the "
                           "middle of the exposure" if self.mid_exposure is not False else
                           "t_host_ns: ImgFrame.getTimestamp() (end of exposure: this depthai "
                           "has no exposure offsets)")
                          + " (depthai host-synced steady clock) + clock_offset_ns -> "
                            "time.monotonic_ns(); t_device_ns: getTimestampDevice() at the "
                            "same exposure offset",
        }

