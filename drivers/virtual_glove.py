"""A virtual ViTaM glove on a pseudo-terminal: the real serial path without hardware.

``VirtualGlove.start()`` opens a pty pair and returns the path of the device end (``/dev/pts/N``);
a writer thread streams encoded frames into the other end, paced at the requested frame rate and
within the byte budget of the emulated baud rate, optionally with the faults real streams show
(garbage bytes, bit flips, truncated frames, ASCII debug lines). Readers open the path with
pyserial exactly like a USB glove.

Each frame carries its index in two never-connected cells (``glove_patterns.STAMP_CELLS``) so
tests can prove zero loss and order.
"""
from __future__ import annotations

import errno
import os
import select
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .glove_codec import encode_frame
from .glove_convert import GloveCalibration, default_calibration
from .glove_layout import GloveLayout, default_layout
from .glove_patterns import load_to_raw, press_pattern, stamp, wave_pattern
from .glove_spec import DEFAULT_BAUD, DEFAULT_RATE_HZ, FRAME_BYTES, line_rate_bytes_per_s

FAULTS = ("noise", "bitflip", "truncate", "text")
BOOT_LINES = (b"ets Jun  8 2016 00:22:57\r\n", b"Initializing Wi-Fi\r\n",
              b"Connected to server\r\n")


@dataclass
class VirtualGloveConfig:
    """Settings of a virtual glove (stored in the session as the glove's ``emulator``).

    rate_hz: frames per second asked for (the baud budget may cap it, see effective_rate);
    byte_order: firmware byte order, ``little`` or ``big``; pattern: ``press`` (synthetic
    grasp), ``wave`` (travelling wave) or ``hot:DIR`` (a HOT sequence's forces); faults: any of
    FAULTS, injected with probability ``fault_rate`` per frame; duration_s / frames: stop after
    that long / that many frames (frames wins; None: run until stopped); baudrate: emulated line
    rate for pacing, bit/s (0 = unlimited); seed: noise and fault seed; hot_force_scale: HOT
    "normalised pressure" -> calibration force units; stamp: write the frame index into the two
    never-connected cells.
    """

    rate_hz: float = DEFAULT_RATE_HZ
    byte_order: str = "little"
    pattern: str = "press"
    faults: tuple[str, ...] = ()
    fault_rate: float = 0.05
    duration_s: float | None = None
    frames: int | None = None
    baudrate: int = DEFAULT_BAUD
    seed: int = 0
    hot_force_scale: float = 1.0
    stamp: bool = True

    def __post_init__(self) -> None:
        if self.byte_order not in ("little", "big"):
            raise ValueError("byte_order must be 'little' or 'big'")
        if not self.rate_hz > 0:
            raise ValueError("rate must be > 0 Hz")
        p = self.pattern if isinstance(self.pattern, str) else ""
        known = p in ("press", "wave") or (p.startswith("hot:") and len(p) > 4)
        if not known:
            raise ValueError(f"unknown pattern {self.pattern!r} (press, wave or hot:DIR)")
        if isinstance(self.faults, str):
            self.faults = parse_faults(self.faults)
        else:
            self.faults = tuple(self.faults)
            bad = [f for f in self.faults if f not in FAULTS]
            if bad:
                raise ValueError(f"unknown fault(s) {', '.join(map(str, bad))}; choose from "
                                 f"{', '.join(FAULTS)}")
        if not 0 <= self.fault_rate <= 1:
            raise ValueError(f"fault_rate must be between 0 and 1, got {self.fault_rate!r}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration must be > 0 s, got {self.duration_s!r}")
        if self.frames is not None and (int(self.frames) != self.frames or self.frames < 0):
            raise ValueError(f"frames must be an integer >= 0, got {self.frames!r}")
        if int(self.baudrate) != self.baudrate or self.baudrate < 0:
            raise ValueError(f"baudrate must be an integer >= 0 (0 = unlimited), got "
                             f"{self.baudrate!r}")
        if not self.hot_force_scale > 0:
            raise ValueError(f"hot_force_scale must be > 0, got {self.hot_force_scale!r}")


@dataclass
class VirtualGloveStats:
    frames_sent: int = 0
    faulty_frames: int = 0
    bytes_sent: int = 0
    bytes_dropped: int = 0          # nobody was reading and the pty buffer was full
    faults: dict = field(default_factory=lambda: {f: 0 for f in FAULTS})


def parse_faults(spec: str | None) -> tuple[str, ...]:
    if not spec:
        return ()
    items = tuple(s.strip() for s in spec.split(",") if s.strip())
    bad = [s for s in items if s not in FAULTS]
    if bad:
        raise ValueError(f"unknown fault(s) {', '.join(bad)}; choose from {', '.join(FAULTS)}")
    return items


class VirtualGlove:
    """Emulated glove on a pty. Use as a context manager or call start()/stop()."""

    def __init__(self, config: VirtualGloveConfig | None = None,
                 layout: GloveLayout | None = None,
                 calibration: GloveCalibration | None = None, **kw) -> None:
        self.config = config or VirtualGloveConfig(**kw)
        self.layout = layout or default_layout()
        self.calib = calibration or default_calibration()
        self.stats = VirtualGloveStats()
        self._rng = np.random.default_rng(self.config.seed)
        self._frame_source = self._make_source(self.config.pattern)
        self._master = self._slave = None
        self.path: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.done = threading.Event()

    # ---- signal ------------------------------------------------------------------------------
    def _make_source(self, pattern: str):
        if pattern == "press":
            pat = press_pattern(self.layout)
        elif pattern == "wave":
            pat = wave_pattern(self.layout)
        elif pattern.startswith("hot:"):
            from .hot import HotSequence, find_sequences

            root = pattern[4:]
            seqs = find_sequences(root)
            if not seqs:
                from .hot import HotFormatError
                raise HotFormatError(f"no HOT sequence under {root}")
            forces = HotSequence(seqs[0]).forces() * self.config.hot_force_scale
            raws = self.calib.raw_from_force(forces)
            conn = self.layout.connected
            raws[:, ~conn] = 0

            def source(i: int, t: float) -> np.ndarray:
                return raws[i % len(raws)].copy()
            return source
        else:
            raise ValueError(f"unknown pattern {pattern!r} (press, wave or hot:DIR)")

        def source(i: int, t: float) -> np.ndarray:
            # Sensor noise seeded by frame index: frame(i) is reproducible.
            rng = np.random.default_rng([self.config.seed, i])
            return load_to_raw(pat(t), self.layout, self.calib, rng)
        return source

    def frame(self, i: int) -> np.ndarray:
        """Raw (24, 48) frame number ``i`` (stamped if configured)."""
        raw = self._frame_source(i, i / self.config.rate_hz)
        return stamp(raw, i) if self.config.stamp else raw

    # ---- lifecycle -----------------------------------------------------------------------------
    def open(self) -> str:
        """Create the pty without streaming yet; returns the device path for pyserial.

        Opening a serial port flushes its input, so a reader that must see frame 0 opens the
        path between ``open()`` and ``start()`` (a real glove streams regardless; see start)."""
        import tty

        if self._master is None:
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.path = os.ttyname(self._slave)
        return self.path

    def start(self) -> str:
        """Start streaming (opening the pty first if needed); returns the device path."""
        if self._thread is not None:
            return self.path
        self.open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="virtual-glove", daemon=True)
        self._thread.start()
        return self.path

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until a finite run (duration/frames) has sent everything."""
        return self.done.wait(timeout)

    def __enter__(self) -> "VirtualGlove":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ---- writer ----------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        """Write all of ``data`` unless nobody reads for 0.2 s (then drop, as a UART would)."""
        mv = memoryview(data)
        while mv and not self._stop.is_set():
            try:
                n = os.write(self._master, mv)
                mv = mv[n:]
                self.stats.bytes_sent += n
            except BlockingIOError:
                _, w, _ = select.select([], [self._master], [], 0.2)
                if not w:
                    self.stats.bytes_dropped += len(mv)
                    return
            except OSError as e:
                if e.errno in (errno.EIO, errno.EBADF):
                    self._stop.set()
                    return
                raise

    def _faulty(self, frame_bytes: bytes) -> tuple[bytes, bytes]:
        """(prefix, frame) after maybe applying one fault."""
        cfg = self.config
        if not cfg.faults or self._rng.random() >= cfg.fault_rate:
            return b"", frame_bytes
        fault = cfg.faults[int(self._rng.integers(len(cfg.faults)))]
        self.stats.faults[fault] += 1
        rng = self._rng
        if fault == "noise":
            return rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes(), frame_bytes
        if fault == "text":
            return f"DBG t={time.monotonic():.3f} heap={int(rng.integers(1e5))}\r\n".encode(), frame_bytes
        self.stats.faulty_frames += 1
        b = bytearray(frame_bytes)
        if fault == "bitflip":
            pos = int(rng.integers(4, len(b)))
            b[pos] ^= 1 << int(rng.integers(8))
            return b"", bytes(b)
        cut = int(rng.integers(1, len(b) - 1))   # truncate
        return b"", bytes(b[:cut])

    def _run(self) -> None:
        cfg = self.config
        budget = line_rate_bytes_per_s(cfg.baudrate) if cfg.baudrate else None
        limit = cfg.frames
        if limit is None and cfg.duration_s is not None:
            limit = int(round(cfg.duration_s * cfg.rate_hz))
        try:
            if "text" in cfg.faults:
                for line in BOOT_LINES:
                    self._write(line)
            t0 = time.monotonic()
            line_free = t0
            i = 0
            while not self._stop.is_set() and (limit is None or i < limit):
                prefix, body = self._faulty(encode_frame(self.frame(i), cfg.byte_order))
                data = prefix + body
                due = max(t0 + i / cfg.rate_hz, line_free)
                delay = due - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    break
                self._write(data)
                if budget:
                    line_free = max(line_free, due) + len(data) / budget
                self.stats.frames_sent += 1
                i += 1
        finally:
            self.done.set()


def effective_rate(rate_hz: float, baudrate: int = DEFAULT_BAUD) -> float:
    """Frame rate the virtual glove actually reaches: the requested rate, capped by the link."""
    if not baudrate:
        return rate_hz
    return min(rate_hz, line_rate_bytes_per_s(baudrate) / FRAME_BYTES)
