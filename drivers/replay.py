"""Replay and synthetic drivers: recorded or generated data behind the real device interface.

- ``HotReplayCamera``: serves a HOT sequence's point clouds (PointFrame, HOT normalised frame)
  at a chosen rate.
- ``HotReplayGlove``: serves a HOT sequence's ``force`` arrays through the inverse calibration
  (raw counts).
- ``SyntheticCamera``: a cheap procedural 640x400 depth scene (a sphere circling in front of a
  box and a wall) for demos, tests and benchmarks.

Replaying a recorded session (.h5) needs the session reader, one layer up: ``sessions.replay``
(``ReplayCamera`` / ``ReplayGlove`` serve a session file or a HOT directory, the ``replay:PATH``
source spec). Its classes extend the HOT ones here through ``_open_file`` / ``_frame``.

All are ``StreamDevice``s built from one config dataclass (``ReplayCameraConfig``,
``ReplayGloveConfig``, ``SyntheticCameraConfig``): open/start/read/latest/iteration/counters/
events; finite sources end with state FINISHED (read() raises EndOfStream) unless
``loop=True``. Frames get fresh host times (time.monotonic_ns() at publication);
``t_device_ns`` is the original time of the frame.
"""
from __future__ import annotations

import abc
import numbers
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .camera import DepthFrame, Intrinsics, PointFrame
from .device import DeviceNotFound, DeviceState, StreamDevice, make_config
from .glove import GloveFrame
from .glove_convert import default_calibration
from .hot import FORCE_UNITS_PER_HOT, HotFormatError, HotSequence, find_sequences


def _check_int(name: str, value, low: int, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


def _check_source(source) -> str:
    if not isinstance(source, (str, Path)) or not str(source).strip():
        raise ValueError(f"replay needs a source path (a session file or a HOT sequence "
                         f"directory), got {source!r}")
    return str(source)


def _check_rate(rate_hz) -> None:
    if rate_hz is not None and not rate_hz > 0:
        raise ValueError("replay rate must be > 0")


@dataclass
class ReplayCameraConfig:
    """A replay camera. source: a HOT sequence directory (or a root holding one) or a session
    file; rate_hz: frames per second (None: a session's recorded timing, 30 fps for HOT);
    loop: start again at the end; realtime: pace the frames (False: as fast as read);
    queue_size: frames queued before the oldest is dropped."""

    source: str
    rate_hz: float | None = None
    loop: bool = False
    realtime: bool = True
    queue_size: int = 64

    def __post_init__(self) -> None:
        self.source = _check_source(self.source)
        _check_rate(self.rate_hz)
        _check_int("replay queue_size", self.queue_size, 1)


@dataclass
class ReplayGloveConfig:
    """A replay glove. source, rate_hz (None: a session's recorded timing, 40 Hz for HOT), loop,
    realtime, queue_size: as ReplayCameraConfig; force_scale: factor on a HOT sequence's forces
    before the inverse calibration (default ``FORCE_UNITS_PER_HOT``: the newtons a glove would
    read, so that a recording of the replay reads back the HOT forces, as a real glove's does)."""

    source: str
    rate_hz: float | None = None
    force_scale: float = FORCE_UNITS_PER_HOT
    loop: bool = False
    realtime: bool = True
    queue_size: int = 512

    def __post_init__(self) -> None:
        self.source = _check_source(self.source)
        _check_rate(self.rate_hz)
        if not self.force_scale > 0:
            raise ValueError(f"replay force_scale must be > 0, got {self.force_scale!r}")
        _check_int("replay queue_size", self.queue_size, 1)


def _hot_sequence(path: Path) -> HotSequence:
    try:
        return HotSequence(path)
    except HotFormatError:
        seqs = find_sequences(path)
        if not seqs:
            raise HotFormatError(f"no HOT sequence (DepthNNN/FrameNNN/pointcloud.npz) under {path}") from None
        return HotSequence(seqs[0])


class _Paced(StreamDevice):
    """Shared pacing loop: publish frame i at t0 + i / rate (or at recorded times).

    ``rate_hz`` is the rate in use (the config's, or the source's default once opened)."""

    def __init__(self, config) -> None:
        super().__init__(config.queue_size)
        self.config = config
        self.source = Path(config.source)
        self.rate_hz = config.rate_hz
        self.loop = config.loop
        self.realtime = config.realtime
        self._n = 0
        self._times_ns: np.ndarray | None = None   # recorded times, for rate_hz=None

    def __str__(self) -> str:
        return f"replay({self.source})"

    @abc.abstractmethod
    def _frame(self, i: int, t_host_ns: int, seq: int):
        """Frame ``i`` of the source, stamped with ``t_host_ns`` and numbered ``seq``."""

    def _existing_source(self) -> Path:
        if not self.source.exists():
            raise DeviceNotFound(f"replay source {self.source} does not exist")
        return self.source

    def _open(self) -> None:
        p = self._existing_source()
        if p.is_file():
            self._open_file(p)
        else:
            try:
                self._open_hot(_hot_sequence(p))
            except HotFormatError as e:
                raise DeviceNotFound(str(e)) from None

    def _open_file(self, path: Path) -> None:
        """A file source. Here only HOT directories are served; ``sessions.replay`` serves
        session files."""
        raise DeviceNotFound(f"replay source {path} is a file, not a HOT directory (session files "
                             f"are replayed by sessions.replay)")

    @abc.abstractmethod
    def _open_hot(self, seq: HotSequence) -> None:
        """Serve the HOT sequence ``seq``."""

    def _close(self) -> None:
        pass

    def _due(self, i: int) -> float:
        if self.rate_hz is None and self._times_ns is not None and len(self._times_ns):
            return (int(self._times_ns[i]) - int(self._times_ns[0])) / 1e9
        return i / (self.rate_hz or 30.0)

    def _run(self) -> None:
        seq = 0
        while not self._stop.is_set():
            t0 = time.monotonic()
            for i in range(self._n):
                if self._stop.is_set():
                    return
                if self.realtime:
                    delay = t0 + self._due(i) - time.monotonic()
                    if delay > 0 and self._stop.wait(delay):
                        return
                self._publish(self._frame(i, time.monotonic_ns(), seq))
                seq += 1
            if not self.loop or self._n == 0:
                break
            if self.rate_hz:   # keep the period across the loop seam
                self._stop.wait(max(0.0, t0 + self._n / self.rate_hz - time.monotonic()))
        self.state = DeviceState.FINISHED
        self.log_event("end", f"{self.kind}: replay finished after {seq} frames")

    def __len__(self) -> int:
        return self._n


class HotReplayCamera(_Paced):
    """Point frames from a HOT sequence directory (or a root holding one), served as float32
    PointFrames in the HOT normalised frame (``frame='hot_normalised'``), 30 fps unless
    ``rate_hz`` says otherwise. ``config``: a ReplayCameraConfig, or a source path with its
    fields as keywords."""

    kind = "camera"

    def __init__(self, config: ReplayCameraConfig | str | Path, **settings) -> None:
        if isinstance(config, ReplayCameraConfig):
            cfg = make_config(ReplayCameraConfig, config, settings)
        else:
            cfg = make_config(ReplayCameraConfig, None, {"source": config, **settings})
        super().__init__(cfg)
        self._hot: HotSequence | None = None

    def _open_hot(self, seq: HotSequence) -> None:
        self._hot = seq
        self._n = len(seq)
        if self.rate_hz is None:
            self.rate_hz = 30.0

    def _frame(self, i: int, t_host_ns: int, seq: int):
        pts = self._hot[i].pointcloud()["points"]
        t_dev = int(round(i * 1e9 / (self.rate_hz or 30.0)))
        return PointFrame(np.asarray(pts, dtype=np.float32), t_host_ns, t_dev, seq,
                          frame="hot_normalised")

    def _source_type(self) -> str:
        return "hot"

    def describe(self) -> dict:
        return {"kind": self.kind, "replay": str(self.source), "rate_hz": self.rate_hz,
                "loop": self.loop, "frames": self._n, "source_type": self._source_type()}


class HotReplayGlove(_Paced):
    """Glove frames from a HOT sequence's ``force`` (through the inverse calibration, times
    ``force_scale``), 40 Hz unless ``rate_hz`` says otherwise. ``calibration``: the table whose
    inverse turns forces into raw counts (default: the built-in one). ``config``: a
    ReplayGloveConfig, or a source path with its fields as keywords."""

    kind = "glove"

    def __init__(self, config: ReplayGloveConfig | str | Path, *, calibration=None,
                 **settings) -> None:
        if isinstance(config, ReplayGloveConfig):
            cfg = make_config(ReplayGloveConfig, config, settings)
        else:
            cfg = make_config(ReplayGloveConfig, None, {"source": config, **settings})
        super().__init__(cfg)
        self.calibration = calibration
        self.force_scale = float(cfg.force_scale)
        self._raw: np.ndarray | None = None

    def _open_hot(self, seq: HotSequence) -> None:
        try:
            forces = seq.forces()
        except HotFormatError as e:
            raise DeviceNotFound(str(e)) from None
        calib = self.calibration or default_calibration()
        self._raw = calib.raw_from_force(forces * self.force_scale)
        self._n = len(self._raw)
        if self.rate_hz is None:
            self.rate_hz = 40.0

    def _frame(self, i: int, t_host_ns: int, seq: int) -> GloveFrame:
        return GloveFrame(np.array(self._raw[i], dtype=np.uint16), t_host_ns, seq)

    @property
    def byte_order(self):
        return None

    def describe(self) -> dict:
        return {"kind": self.kind, "replay": str(self.source), "rate_hz": self.rate_hz,
                "loop": self.loop, "frames": self._n, "force_scale": self.force_scale}


@dataclass
class SyntheticCameraConfig:
    """The procedural depth camera. fps: frames per second; width, height: image size, pixels;
    cycle: distinct images rendered at open and repeated (cheap at any rate); frames: stop
    (FINISHED) after that many (None: run until stopped); seed: noise seed; queue_size: frames
    queued before the oldest is dropped."""

    fps: float = 30.0
    width: int = 640
    height: int = 400
    cycle: int = 60
    frames: int | None = None
    seed: int = 0
    queue_size: int = 64

    def __post_init__(self) -> None:
        if isinstance(self.fps, bool) or not isinstance(self.fps, numbers.Real) or not self.fps > 0:
            raise ValueError("fps must be > 0")
        _check_int("synthetic camera width", self.width, 1)
        _check_int("synthetic camera height", self.height, 1)
        _check_int("synthetic camera cycle", self.cycle, 1)
        _check_int("synthetic camera frames", self.frames, 0, allow_none=True)
        _check_int("synthetic camera seed", self.seed, 0)
        _check_int("synthetic camera queue_size", self.queue_size, 1)


SYNTHETIC_INTRINSICS = Intrinsics(640, 400, 400.0, 400.0, 319.5, 199.5)


class SyntheticCamera(StreamDevice):
    """Procedural depth (uint16 mm): a wall at 900 mm, a box on the left, a sphere circling in
    front, with depth-dependent noise and a few holes. Frames cycle through ``cycle`` precomputed
    images (cheap enough for 90 fps benchmarks). ``frames``: stop (FINISHED) after that many.
    ``config``: a SyntheticCameraConfig, or its fields as keywords."""

    kind = "camera"

    def __init__(self, config: SyntheticCameraConfig | None = None, **settings) -> None:
        cfg = make_config(SyntheticCameraConfig, config, settings)
        super().__init__(cfg.queue_size)
        self.config = cfg
        self.fps = float(cfg.fps)
        self.intrinsics = SYNTHETIC_INTRINSICS.scaled(cfg.width, cfg.height)
        self.cycle = cfg.cycle
        self.frames = cfg.frames    # an attribute, not the config: a subclass may change it
        self.seed = cfg.seed
        self._images: list[np.ndarray] = []

    def __str__(self) -> str:
        return f"synthetic({self.fps:g} fps)"

    def _open(self) -> None:
        self._images = [self.render(i) for i in range(self.cycle)]

    def _close(self) -> None:
        self._images = []

    def render(self, i: int) -> np.ndarray:
        """Depth image i of the cycle (uint16 mm)."""
        K = self.intrinsics
        rng = np.random.default_rng(self.seed + i)
        u = (np.arange(K.width) - K.cx) / K.fx
        v = (np.arange(K.height) - K.cy) / K.fy
        uu, vv = np.meshgrid(u, v)
        z = np.full(uu.shape, 900.0)
        # box: x in [-0.25, -0.1] m, z 650..750 mm front face
        xb = uu * 700.0
        box = (xb > -250) & (xb < -100) & (vv * 700.0 > -50) & (vv * 700.0 < 150)
        z = np.where(box, 700.0, z)
        # sphere r = 60 mm circling at 500 mm
        a = 2 * np.pi * i / self.cycle
        c = np.array([80.0 * np.cos(a), 50.0 * np.sin(a), 500.0 + 40.0 * np.sin(2 * a)])
        r = 60.0
        d = np.stack([uu, vv, np.ones_like(uu)], -1)
        dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
        b = dn @ c
        disc = b * b - (c @ c - r * r)
        hit = disc > 0
        tt = b - np.sqrt(np.where(hit, disc, 0.0))
        zs = tt * dn[..., 2]
        z = np.where(hit & (zs < z), zs, z)
        z = z + rng.normal(0.0, 1.0, z.shape) * (z / 1000.0) ** 2 * 2.0
        out = np.rint(z).astype(np.uint16)
        out[rng.random(z.shape) < 0.01] = 0     # dropouts
        return out

    def _run(self) -> None:
        t0 = time.monotonic()
        i = 0
        while not self._stop.is_set() and (self.frames is None or i < self.frames):
            delay = t0 + i / self.fps - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            t = time.monotonic_ns()
            self._publish(DepthFrame(self._images[i % self.cycle], self.intrinsics, t, t, i))
            i += 1
        if not self._stop.is_set():
            self.state = DeviceState.FINISHED

    def describe(self) -> dict:
        return {"kind": self.kind, "synthetic": True, "fps": self.fps,
                "width": self.intrinsics.width, "height": self.intrinsics.height,
                "intrinsics": self.intrinsics.to_dict()}
