"""A virtual ViTaM glove on a pseudo-terminal: the real serial path without hardware.

``VirtualGlove.start()`` opens a pty pair and returns the path of the device end (``/dev/pts/N``);
a writer thread streams encoded frames into the other end, paced at the requested frame rate and
within the byte budget of the emulated baud rate, optionally with the faults real streams show
(garbage bytes, bit flips, truncated frames, ASCII debug lines). Readers open the path with
pyserial exactly like a USB glove.

Each frame carries its index in two never-connected cells (``glove_patterns.STAMP_CELLS``) so
tests can prove zero loss and order.

Field faults, each counted in ``stats`` so a test can compare injected with detected:
``unplug()`` (the adapter disappears: the pty closes under the reader), ``replug(new_path=True)``
(it comes back, under a new ``/dev/pts/N`` when asked; the frame index moved on meanwhile),
``stall(seconds)`` (the firmware goes silent, then resumes with the next index),
``set_dtr(level)`` / ``set_rts(level)`` (a DTR change resets the board: frame index back to 0
after a ``boot_s`` pause; ``serial_class()`` is a pyserial class that hands its modem lines to
the glove, since a pty carries none) and ``VirtualGloveConfig(corrupt_fraction=0.01)`` (one
byte of that fraction of frames corrupted: exactly one frame lost on the wire each).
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
from .glove_spec import DEFAULT_BAUD, DEFAULT_RATE_HZ, FRAME_BYTES, N_TAXELS, line_rate_bytes_per_s
from .hot import FORCE_UNITS_PER_HOT

FAULTS = ("noise", "bitflip", "truncate", "text")
BOOT_LINES = (b"ets Jun  8 2016 00:22:57\r\n", b"Initializing Wi-Fi\r\n",
              b"Connected to server\r\n")


@dataclass
class VirtualGloveConfig:
    """Settings of a virtual glove (stored in the session as the glove's ``emulator``).

    rate_hz: frames per second asked for (the baud budget may cap it, see effective_rate);
    byte_order: firmware byte order, ``little`` or ``big``; pattern: ``press`` (synthetic
    grasp), ``wave`` (travelling wave), both peaking at ``glove_patterns.PEAK_FORCE`` (12 N,
    the real HOT sample's strongest taxel), or ``hot:DIR`` (a HOT sequence's forces); faults: any of
    FAULTS, injected with probability ``fault_rate`` per frame; duration_s / frames: stop after
    that long / that many frames (frames wins; None: run until stopped); baudrate: emulated line
    rate for pacing, bit/s (0 = unlimited); seed: noise and fault seed; hot_force_scale: HOT
    "normalised pressure" -> calibration force units (default ``drivers.hot.FORCE_UNITS_PER_HOT``); stamp: write the frame index into the two
    never-connected cells; corrupt_fraction: fraction of frames sent with one byte corrupted
    (header or a sample's high byte, so the frame is certainly rejected and exactly one frame is
    lost on the wire; counted in ``stats.frames_corrupted``; never the first frame after a
    start, replug or reset, which a reader cannot tell from a partial frame); boot_s: boot pause after a reset
    (DTR toggled, see ``VirtualGlove.set_dtr``).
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
    hot_force_scale: float = FORCE_UNITS_PER_HOT
    stamp: bool = True
    corrupt_fraction: float = 0.0
    boot_s: float = 0.3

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
        if not 0 <= self.corrupt_fraction <= 1:
            raise ValueError(f"corrupt_fraction must be between 0 and 1, got "
                             f"{self.corrupt_fraction!r}")
        if not 0 <= self.boot_s < 60:
            raise ValueError(f"boot_s must be between 0 and 60 s, got {self.boot_s!r}")
        if not self.hot_force_scale > 0:
            raise ValueError(f"hot_force_scale must be > 0, got {self.hot_force_scale!r}")


@dataclass
class VirtualGloveStats:
    frames_sent: int = 0
    faulty_frames: int = 0
    bytes_sent: int = 0
    bytes_dropped: int = 0          # nobody was reading and the pty buffer was full
    faults: dict = field(default_factory=lambda: {f: 0 for f in FAULTS})
    frames_corrupted: int = 0       # corrupt_fraction: frames certainly lost on the wire
    resets: int = 0                 # DTR toggles seen (each restarts the frame index)
    stalls: int = 0                 # stall() calls
    stalled_s: float = 0.0          # seconds asked for by stall()
    unplugs: int = 0
    replugs: int = 0
    frames_unplugged: int = 0       # frames the glove produced while unplugged (never sent)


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
        self._lock = threading.Lock()
        self._life = threading.RLock()      # open / start / halt
        self._wake = threading.Event()      # a reset or stall asked for: the writer re-plans
        self._i = 0                         # next frame index
        self._dtr = False                   # modem lines as the glove sees them (idle: low)
        self._rts = False
        self._reset_pending = False
        self._stall_until = 0.0
        self._unplugged_at: float | None = None
        self._unplugging = False
        self._paths_used: set[str] = set()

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
        with self._life:
            if self._master is None:
                self._master, self._slave, self.path = _openpty()
                self._paths_used.add(self.path)
            return self.path

    def start(self) -> str:
        """Start streaming (opening the pty first if needed); returns the device path."""
        with self._life:
            if self._thread is not None:
                return self.path
            self.open()
            # each writer has its own stop event and pty: a stop racing a restart (a reader
            # reconnecting while a test pulls the cable) never leaves two writers on one pty
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._run, args=(self._stop, self._master),
                                            name="virtual-glove", daemon=True)
            self._thread.start()
            return self.path

    def _halt(self) -> None:
        with self._life:
            thread, self._thread = self._thread, None
            self._stop.set()
            fds = (self._master, self._slave)
            self._master = self._slave = None
        self._wake.set()
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)
        for fd in fds:
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass

    def stop(self) -> None:
        """Stop streaming and close the pty; a later start() begins again at frame 0. An
        unplugged glove is still powered: it keeps its count for ``replug``."""
        self._halt()
        if not self.unplugged:
            self._i = 0

    # ---- field faults ------------------------------------------------------------------------
    def unplug(self) -> None:
        """The adapter disappears: the pty closes under the reader (it sees an I/O error). The
        glove keeps counting frames (``stats.frames_unplugged``) until ``replug``."""
        # Unplugged before the pty closes: a reader that sees the I/O error and reconnects at
        # once must find the adapter gone, not a fresh pty that open() would make.
        self._unplugged_at = time.monotonic()
        self._unplugging = True
        try:
            self._halt()
        finally:
            self._unplugging = False
        self.path = None
        self.stats.unplugs += 1

    @property
    def unplugged(self) -> bool:
        """Between ``unplug()`` and ``replug()``."""
        return self._unplugged_at is not None

    def replug(self, new_path: bool = True) -> str:
        """The adapter comes back and streams on; with ``new_path`` under a ``/dev/pts/N`` it
        never had (as ``/dev/ttyUSB0`` coming back as ``/dev/ttyUSB1``); without, whatever pty
        the system gives (often the old one). Returns the path."""
        if not self.unplugged:
            self.unplug()
        if self._unplugged_at is not None:
            missed = int((time.monotonic() - self._unplugged_at) * self.config.rate_hz)
            self._i += missed
            self.stats.frames_unplugged += missed
            self._unplugged_at = None
        spare = []
        try:
            while True:
                m, sl, path = _openpty()
                if not new_path or path not in self._paths_used:
                    break
                spare.append((m, sl))
                if len(spare) > 64:
                    raise RuntimeError("no pseudo-terminal with a new path is free")
        finally:
            for fds in spare:
                for fd in fds:
                    os.close(fd)
        with self._life:
            self._master, self._slave, self.path = m, sl, path
            self._paths_used.add(path)
        self.stats.replugs += 1
        return self.start()

    def stall(self, seconds: float) -> None:
        """The firmware goes silent for ``seconds`` (no bytes), then resumes with the next
        frame index (nothing is lost: the frames were never made)."""
        if not seconds > 0:
            raise ValueError(f"stall needs seconds > 0, got {seconds!r}")
        with self._lock:
            self._stall_until = max(self._stall_until, time.monotonic()) + seconds
            self.stats.stalls += 1
            self.stats.stalled_s += seconds
        self._wake.set()

    def set_dtr(self, level: bool) -> None:
        """The DTR line as the host drives it. A change resets the board (auto-reset circuit):
        frame index back to 0 after a ``boot_s`` pause."""
        level = bool(level)
        with self._lock:
            if level == self._dtr:
                return
            self._dtr = level
            self.stats.resets += 1
            self._reset_pending = True
        self._wake.set()

    def set_rts(self, level: bool) -> None:
        """The RTS line as the host drives it (recorded; this board resets on DTR only)."""
        self._rts = bool(level)

    @property
    def dtr(self) -> bool:
        return self._dtr

    @property
    def rts(self) -> bool:
        return self._rts

    def usb_ports(self, serial_number: str = "VG000123", description: str = "CP2102 (virtual)"):
        """A port lister (``serial.tools.list_ports.comports`` stand-in) that shows this glove
        as a USB-serial adapter (CP2102, VID:PID 10C4:EA60) under whatever pty it has now, so
        the driver's re-find-by-USB-identity path can be exercised without hardware."""
        from types import SimpleNamespace

        def comports():
            # from the first moment of unplug(): a reader that reconnects while the pty is
            # still closing must not be shown the old path (a parallel process may already
            # hold a new pty under that name)
            if self.path is None or self.unplugged:
                return []
            return [SimpleNamespace(device=self.path, vid=0x10C4, pid=0xEA60,
                                    serial_number=serial_number, description=description,
                                    manufacturer="Silicon Labs", location="1-1", hwid="USB")]
        return comports

    def serial_class(self):
        """A pyserial ``Serial`` class whose modem-line updates reach this glove (the ioctl a
        pty cannot carry is the only part replaced)."""
        import serial

        glove = self

        class VirtualGloveSerial(serial.Serial):
            def _update_dtr_state(self):
                glove.set_dtr(self._dtr_state)

            def _update_rts_state(self):
                glove.set_rts(self._rts_state)

        return VirtualGloveSerial

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until a finite run (duration/frames) has sent everything."""
        return self.done.wait(timeout)

    def __enter__(self) -> "VirtualGlove":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ---- writer ----------------------------------------------------------------------------------
    def _write(self, data: bytes, stop: threading.Event, master: int) -> None:
        """Write all of ``data`` unless nobody reads for 0.2 s (then drop, as a UART would)."""
        mv = memoryview(data)
        while mv and not stop.is_set():
            try:
                n = os.write(master, mv)
                mv = mv[n:]
                self.stats.bytes_sent += n
            except BlockingIOError:
                _, w, _ = select.select([], [master], [], 0.2)
                if not w:
                    self.stats.bytes_dropped += len(mv)
                    return
            except OSError as e:
                if e.errno in (errno.EIO, errno.EBADF):
                    stop.set()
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

    def _corrupt(self, frame_bytes: bytes) -> bytes:
        """``corrupt_fraction``: one byte damaged so the frame is certainly rejected and no
        header appears where there was none (a header byte, or a sample's high byte, which
        holds at most 0x0F and becomes 0x1_)."""
        cfg = self.config
        if not cfg.corrupt_fraction or self._rng.random() >= cfg.corrupt_fraction:
            return frame_bytes
        if self._first:     # a reader cannot tell it from the partial frame it opens on
            return frame_bytes
        b = bytearray(frame_bytes)
        k = int(self._rng.integers(0, 4 + N_TAXELS))
        if k < 4:
            b[k] ^= 0x01 if b[k] == 0xFF else 0x10       # start flag / length field
        else:
            hi = 4 + 2 * (k - 4) + (1 if cfg.byte_order == "little" else 0)
            b[hi] ^= 0x10
        self.stats.frames_corrupted += 1
        return bytes(b)

    def _run(self, stop: threading.Event, master: int) -> None:
        cfg = self.config
        budget = line_rate_bytes_per_s(cfg.baudrate) if cfg.baudrate else None
        limit = cfg.frames
        if limit is None and cfg.duration_s is not None:
            limit = int(round(cfg.duration_s * cfg.rate_hz))
        try:
            if "text" in cfg.faults and self._i == 0:
                for line in BOOT_LINES:
                    self._write(line, stop, master)
            i = self._i
            self._first = True
            t0 = time.monotonic() - i / cfg.rate_hz
            line_free = time.monotonic()
            while not stop.is_set() and (limit is None or self.stats.frames_sent < limit):
                with self._lock:
                    reset, self._reset_pending = self._reset_pending, False
                    stall_left = self._stall_until - time.monotonic()
                    self._wake.clear()
                if reset:                   # DTR toggled: the board reboots
                    if cfg.boot_s and stop.wait(cfg.boot_s):
                        break
                    for line in BOOT_LINES:
                        self._write(line, stop, master)
                    i = self._i = 0
                    self._first = True
                    t0 = line_free = time.monotonic()
                    continue
                if stall_left > 0:          # firmware silent; then the next index, on time
                    self._wake.wait(stall_left)
                    t0 = time.monotonic() - i / cfg.rate_hz
                    continue
                due = max(t0 + i / cfg.rate_hz, line_free)
                delay = due - time.monotonic()
                if delay > 0 and self._wake.wait(delay):
                    continue                # re-plan (reset / stall / stop) before sending
                prefix, body = self._faulty(encode_frame(self.frame(i), cfg.byte_order))
                data = prefix + self._corrupt(body)
                self._write(data, stop, master)
                self._first = False
                if budget:
                    line_free = max(line_free, due) + len(data) / budget
                self.stats.frames_sent += 1
                i += 1
                self._i = i
        finally:
            if not self._unplugging:
                self.done.set()


def _openpty() -> tuple[int, int, str]:
    """A raw pty pair: (master fd, non-blocking; slave fd; slave path)."""
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


def effective_rate(rate_hz: float, baudrate: int = DEFAULT_BAUD) -> float:
    """Frame rate the virtual glove actually reaches: the requested rate, capped by the link."""
    if not baudrate:
        return rate_hz
    return min(rate_hz, line_rate_bytes_per_s(baudrate) / FRAME_BYTES)
