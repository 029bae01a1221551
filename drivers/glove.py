"""The ViTaM glove as a device: serial port (or any pyserial URL) -> timestamped raw frames.

A reader thread does large reads, decodes with ``GloveDecoder`` and publishes ``GloveFrame``s
to a bounded queue (oldest dropped and counted when the consumer falls behind).

Built from one ``GloveConfig`` (``GloveDevice(GloveConfig(port="/dev/ttyUSB0"))``, or the
shorthand ``GloveDevice("/dev/ttyUSB0", baudrate=...)``); port ``emulated`` is an
``EmulatedGlove`` whose virtual glove is configured by ``GloveConfig.emulator``. Source specs
(``emulated``, a port, a pyserial URL) are parsed by ``drivers.sources``.
"""
from __future__ import annotations

import numbers
import time
from dataclasses import dataclass

import numpy as np

from .device import Counters, DeviceError, DeviceNotFound, StreamDevice, make_config
from .errors import first_line
from .glove_codec import GloveDecoder
from .glove_spec import DEFAULT_BAUD, line_rate_bytes_per_s
from .virtual_glove import VirtualGlove, VirtualGloveConfig

EMULATED = "emulated"


@dataclass(frozen=True)
class GloveFrame:
    """One glove frame. raw: (24, 48) uint16 ADC counts; t_host_ns: host time.monotonic_ns()
    estimate of the arrival of the frame's last byte; seq: running number from 0 (per device
    object, continuous across reconnects)."""

    raw: np.ndarray
    t_host_ns: int
    seq: int


@dataclass
class GloveCounters(Counters):
    checksum_errors: int = 0
    bytes_skipped: int = 0
    bytes_read: int = 0


@dataclass
class GloveConfig:
    """Glove driver settings (stored verbatim in every session).

    port: a device path (``/dev/ttyUSB0``, ``COM3``), a pyserial URL (``socket://HOST:PORT``) or
    ``emulated``; baudrate: serial line rate, bit/s; queue_size: frames the driver queue holds
    before dropping the oldest; reconnect: reopen the port after a read error, every
    ``reconnect_interval_s`` seconds; read_timeout_s: pyserial read timeout, seconds;
    emulator: the virtual glove's settings, for port ``emulated`` only (a default one is filled
    in there).
    """

    port: str = EMULATED
    baudrate: int = DEFAULT_BAUD
    queue_size: int = 512
    reconnect: bool = False
    reconnect_interval_s: float = 0.5
    read_timeout_s: float = 0.02
    emulator: VirtualGloveConfig | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.port, str) or not self.port.strip():
            raise ValueError(f"glove port must be a non-empty string, got {self.port!r}")
        if not _is_int(self.baudrate) or self.baudrate <= 0:
            raise ValueError(f"glove baudrate must be a positive integer, got {self.baudrate!r}")
        if not _is_int(self.queue_size) or self.queue_size < 1:
            raise ValueError(f"glove queue_size must be an integer >= 1, got {self.queue_size!r}")
        if not self.reconnect_interval_s > 0:
            raise ValueError(f"glove reconnect_interval_s must be > 0 s, got "
                             f"{self.reconnect_interval_s!r}")
        if not self.read_timeout_s > 0:
            raise ValueError(f"glove read_timeout_s must be > 0 s, got {self.read_timeout_s!r}")
        if self.port == EMULATED:
            if self.emulator is None:
                self.emulator = VirtualGloveConfig()
            elif not isinstance(self.emulator, VirtualGloveConfig):
                raise ValueError("glove emulator settings must be a VirtualGloveConfig")
        elif self.emulator is not None:
            raise ValueError(f"emulator settings apply to port {EMULATED!r} only, not "
                             f"{self.port!r}")


def _is_int(x) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


class GloveDevice(StreamDevice[GloveFrame]):
    """A glove on a serial port or pyserial URL. ``config``: a GloveConfig, or a port string
    with GloveConfig fields as keywords."""

    kind = "glove"

    def __init__(self, config: GloveConfig | str, **settings) -> None:
        if isinstance(config, GloveConfig):
            cfg = make_config(GloveConfig, config, settings)
        else:
            cfg = make_config(GloveConfig, None, {"port": config, **settings})
        super().__init__(cfg.queue_size)
        self.config = cfg
        self._serial = None
        self.decoder = GloveDecoder()
        self._seq = 0
        self._last_t_ns = 0
        self._line_rate = line_rate_bytes_per_s(cfg.baudrate)

    def __str__(self) -> str:
        return f"glove({self.port})"

    def _make_counters(self) -> GloveCounters:
        return GloveCounters()

    @property
    def port(self) -> str:
        return self.config.port

    @property
    def byte_order(self) -> str | None:
        """Firmware byte order detected from the stream (None before the first frame)."""
        return self.decoder.byte_order

    def describe(self) -> dict:
        return {"kind": self.kind, "port": self.port, "baudrate": self.config.baudrate,
                "byte_order": self.byte_order}

    # ---- serial ----------------------------------------------------------------------------------
    def _connect(self):
        import serial  # pyserial

        try:
            return serial.serial_for_url(self.port, baudrate=self.config.baudrate,
                                         timeout=self.config.read_timeout_s)
        except (serial.SerialException, ValueError, OSError) as e:
            msg = first_line(e)
            raise DeviceNotFound(f"cannot open glove port {self.port!r}: {msg}") from None

    def _open(self) -> None:
        self._serial = self._connect()

    def _close(self) -> None:
        s, self._serial = self._serial, None
        if s is not None:
            try:
                s.close()
            except Exception:
                pass

    def _run(self) -> None:
        import serial

        while not self._stop.is_set():
            try:
                ser = self._serial
                if ser is None:
                    raise serial.SerialException("port closed")
                data = ser.read(1)
                if data:
                    waiting = ser.in_waiting
                    if waiting:
                        data += ser.read(waiting)
            except (serial.SerialException, OSError, TypeError, AttributeError) as e:
                if self._stop.is_set():
                    return
                self.counters.read_errors += 1
                if not self._handle_loss(e):
                    return
                continue
            if data:
                self._ingest(data, time.monotonic_ns())

    def _ingest(self, data: bytes, t_ns: int) -> None:
        c = self.counters
        c.bytes_read += len(data)
        self._publish_batch(self.decoder.feed(data), t_ns)

    def _publish_batch(self, batch, t_ns: int) -> None:
        c = self.counters
        st = self.decoder.stats
        c.checksum_errors, c.bytes_skipped = st.checksum_errors, st.bytes_skipped
        if not len(batch):
            return
        # The read returned at t_ns; a frame that ended k bytes before the end of the data took
        # k / line_rate longer to arrive.
        total = st.bytes_in
        lag_ns = (total - batch.end_offsets) * (1e9 / self._line_rate)
        for raw, lag in zip(batch.raw, lag_ns.tolist()):
            # The lag estimate assumes the nominal line rate; a faster link (or a frame held
            # back by the decoder) must still never step back behind the previous stamp.
            t = max(t_ns - int(lag), self._last_t_ns + 1)
            self._last_t_ns = t
            self._publish(GloveFrame(raw, t, self._seq))
            self._seq += 1

    def _handle_loss(self, exc: BaseException) -> bool:
        """Called after a read error. Returns True to keep running (reconnected)."""
        msg = f"glove on {self.port} lost: {first_line(exc)}"
        self._close()
        if not self.config.reconnect:
            self._fail(DeviceError(msg))
            return False
        self.log_event("lost", f"{msg}; reconnecting every {self.config.reconnect_interval_s:g} s")
        # A frame cut by the unplug can never complete; one held back is released.
        self._publish_batch(self.decoder.flush(), time.monotonic_ns())
        ser = self._reconnect(self._connect, self.config.reconnect_interval_s, f"glove on {self.port}")
        if ser is None:
            return False
        self._serial = ser
        return True

    @staticmethod
    def discover() -> list[dict]:
        """Candidate serial ports with their USB ids (does not open them)."""
        from serial.tools import list_ports

        out = []
        for p in list_ports.comports():
            out.append({"kind": "serial", "device": p.device, "description": p.description,
                        "vid": f"{p.vid:04x}" if p.vid is not None else None,
                        "pid": f"{p.pid:04x}" if p.pid is not None else None,
                        "serial_number": p.serial_number, "manufacturer": p.manufacturer,
                        "hwid": p.hwid})
        return out


class EmulatedGlove(GloveDevice):
    """A GloveDevice reading a VirtualGlove it starts itself (the port word ``emulated``).

    Frames travel the real path: encoder -> pty -> pyserial -> decoder. ``config``: a
    GloveConfig with port ``emulated`` (its ``emulator`` configures the virtual glove);
    ``emulator_config`` is the shorthand for that field; ``emulator``: a ready VirtualGlove
    (e.g. the calibration bench) to read instead of building one.
    """

    def __init__(self, config: GloveConfig | None = None, *,
                 emulator_config: VirtualGloveConfig | None = None,
                 emulator: VirtualGlove | None = None, **settings) -> None:
        if emulator is not None:
            emulator_config = emulator.config
        if emulator_config is not None:
            settings["emulator"] = emulator_config
        if config is None:
            settings.setdefault("port", EMULATED)
        cfg = make_config(GloveConfig, config, settings)
        if cfg.port != EMULATED:
            raise ValueError(f"an emulated glove has port {EMULATED!r}, not {cfg.port!r}")
        self.emulator = emulator if emulator is not None else VirtualGlove(cfg.emulator)
        super().__init__(cfg)

    def __str__(self) -> str:
        path = self.emulator.path
        return f"glove({EMULATED} {path})" if path else f"glove({EMULATED})"

    def _connect(self):
        import serial

        path = self.emulator.open()
        try:
            ser = serial.serial_for_url(path, baudrate=self.config.baudrate,
                                        timeout=self.config.read_timeout_s)
        except (serial.SerialException, OSError) as e:
            raise DeviceNotFound(f"cannot open the virtual glove: {e}") from None
        self.emulator.start()   # after the port is open, so frame 0 is not flushed away
        return ser

    def _close(self) -> None:
        super()._close()
        self.emulator.stop()

    def describe(self) -> dict:
        d = super().describe()
        d.update(emulated=True, device_path=self.emulator.path, pattern=self.emulator.config.pattern,
                 rate_hz=self.emulator.config.rate_hz)
        return d
