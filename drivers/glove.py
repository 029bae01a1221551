"""The ViTaM glove as a device: serial port (or any pyserial URL) -> timestamped raw frames.

A reader thread does large reads, decodes with ``GloveDecoder`` and publishes ``GloveFrame``s
to a bounded queue (oldest dropped and counted when the consumer falls behind).

Built from one ``GloveConfig`` (``GloveDevice(GloveConfig(port="/dev/ttyUSB0"))``, or the
shorthand ``GloveDevice("/dev/ttyUSB0", baudrate=...)``); port ``emulated`` is an
``EmulatedGlove`` whose virtual glove is configured by ``GloveConfig.emulator``. Source specs
(``emulated``, a port, a pyserial URL) are parsed by ``drivers.sources``.
"""
from __future__ import annotations

import collections
import errno
import math
import numbers
import os
import time
from dataclasses import dataclass

import numpy as np

from .device import (Counters, DeviceError, DeviceLost, DeviceNotFound, DeviceState, StreamDevice,
                     frames_missed, make_config)
from .errors import PortBusy, first_line
from .glove_codec import GloveDecoder
from .glove_spec import DEFAULT_BAUD, FRAME_BYTES
from .virtual_glove import VirtualGlove, VirtualGloveConfig

EMULATED = "emulated"
BY_ID_DIR = "/dev/serial/by-id"     # udev's stable names of USB serial adapters (Linux)


@dataclass(frozen=True)
class GloveFrame:
    """One glove frame. raw: (24, 48) uint16 ADC counts; t_host_ns: host time.monotonic_ns()
    stamp of the frame, fitted against the frame index (see ``FrameClock``; the stamp the
    recorder uses); seq: running number from 0 (per device object, continuous across
    reconnects; frames lost on the wire take no number, see ``GloveCounters.frames_lost``);
    t_receive_ns: raw host time at which the read that completed the frame returned."""

    raw: np.ndarray
    t_host_ns: int
    seq: int
    t_receive_ns: int | None = None


@dataclass
class GloveCounters(Counters):
    """``dropped`` counts only this device's queue overflow. checksum_errors, bytes_skipped:
    the decoder's; resyncs: times the decoder skipped bytes between two accepted frames;
    frames_lost: frames inferred lost on the wire (corrupted or cut) from those skipped bytes;
    stalls: times no frame arrived for ``stall_timeout_s``."""

    checksum_errors: int = 0
    bytes_skipped: int = 0
    bytes_read: int = 0
    resyncs: int = 0
    frames_lost: int = 0
    stalls: int = 0


@dataclass
class GloveConfig:
    """Glove driver settings (stored verbatim in every session).

    port: a device path (``/dev/ttyUSB0``, ``/dev/serial/by-id/...``, ``COM3``), a pyserial URL
    (``socket://HOST:PORT``) or ``emulated``; baudrate: serial line rate, bit/s; queue_size:
    frames the driver queue holds before dropping the oldest; reconnect: reopen the port after
    a read error (or a persistent stall), every ``reconnect_interval_s`` seconds; a USB adapter
    that comes back under another name is found again by its USB serial number / VID:PID;
    read_timeout_s: pyserial read timeout, seconds; exclusive: lock the port on open (POSIX) so
    a second program gets "port busy" instead of stealing frames; dtr, rts: level of the modem
    lines on open (False: deasserted, so boards with an auto-reset circuit do not reboot on
    every open; True asserts the line); stall_timeout_s: no frame for this long -> a ``stall``
    event and state ``stalled`` (0 disables); stall_reconnect_s: a stall lasting this much
    longer counts as a lost device (reconnected when ``reconnect`` is on; 0 disables);
    emulator: the virtual glove's settings, for port ``emulated`` only (a default one is filled
    in there).
    """

    port: str = EMULATED
    baudrate: int = DEFAULT_BAUD
    queue_size: int = 512
    reconnect: bool = False
    reconnect_interval_s: float = 0.5
    read_timeout_s: float = 0.02
    exclusive: bool = True
    dtr: bool = False
    rts: bool = False
    stall_timeout_s: float = 2.0
    stall_reconnect_s: float = 5.0
    emulator: VirtualGloveConfig | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.port, str) or not self.port.strip():
            raise ValueError(f"glove port must be a non-empty string, got {self.port!r}")
        if not _is_int(self.baudrate) or self.baudrate <= 0:
            raise ValueError(f"glove baudrate must be a positive integer, got {self.baudrate!r}")
        if not _is_int(self.queue_size) or self.queue_size < 1:
            raise ValueError(f"glove queue_size must be an integer >= 1, got {self.queue_size!r}")
        for name in ("reconnect_interval_s", "read_timeout_s"):
            v = getattr(self, name)
            if not _is_real(v) or not 0 < v < math.inf:
                raise ValueError(f"glove {name} must be > 0 s, got {v!r}")
        for name in ("stall_timeout_s", "stall_reconnect_s"):
            v = getattr(self, name)
            if not _is_real(v) or not 0 <= v < math.inf:
                raise ValueError(f"glove {name} must be >= 0 s (0 disables), got {v!r}")
        for name in ("exclusive", "dtr", "rts"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"glove {name} must be true or false, got "
                                 f"{getattr(self, name)!r}")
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


def _is_real(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and not math.isnan(x)


def infer_lost_frames(skipped: int) -> int:
    """Frames lost on the wire, from the bytes skipped between two accepted frames.

    A corrupted frame (bad checksum, damaged header) is skipped whole (``FRAME_BYTES``); a cut
    frame leaves part of itself; noise and debug text between frames are short. So: whole
    frames, rounded (more than half a frame of skipped bytes is one lost frame)."""
    return int((skipped + FRAME_BYTES // 2) // FRAME_BYTES) if skipped > 0 else 0


class FrameClock:
    """Host time fitted against frame index: ``t = a + P * k``.

    The firmware sends at a fixed period P, so the k-th frame left the glove at a + P k; what
    the host sees (``r_k``, when a read returned) is that plus a delay that is never negative
    and varies (USB latency timer, scheduling, backlog after a stall, bursts of a socket). Over
    a sliding window the fit is the *minimum-delay line*: the line below every point that is
    closest to them on average (the linear programme of network clock-skew estimation, solved
    on the lower convex hull: the hull edge over the window's mean index). So jitter and bursts
    are removed and a stamp is never later than its receive time. Frame indices advance by the
    frames inferred lost (``skip``). The fit restarts (``reset``) after a reconnect or a stall,
    and re-anchors by itself when frames keep arriving late at the normal spacing (the firmware
    paused without losing frames). Until ``min_points`` frames (with no period known yet) the
    raw receive time is the stamp.
    """

    def __init__(self, window: int = 256, min_points: int = 16, late_frames: int = 8) -> None:
        self.window, self.min_points, self.late_frames = window, min_points, late_frames
        self.period_ns: float | None = None
        self.reanchors = 0
        self.k = -1            # index of the last frame added (never renumbered)
        self.reset()

    def reset(self) -> None:
        """Forget the points (a new link, or a stall): the offset is found again, the period is
        kept as the prior."""
        self._k: collections.deque = collections.deque(maxlen=self.window)
        self._r: collections.deque = collections.deque(maxlen=self.window)
        self._fit: tuple[float, float] | None = None   # (offset at k=0, period)

    def skip(self, n: int) -> None:
        """``n`` frames went missing: the next frame's index advances by ``n`` more."""
        self.k += int(n)

    def add(self, r_ns: int) -> int:
        """The next frame, received at ``r_ns``; returns its index."""
        self.k += 1
        self._k.append(self.k)
        self._r.append(int(r_ns))
        return self.k

    def at(self, k: int, r_ns: int) -> int:
        """Stamp of frame ``k`` received at ``r_ns`` (after ``update``)."""
        if self._fit is None:
            return int(r_ns)
        a, p = self._fit
        return int(min(a + p * k, r_ns))

    def stamp(self, r_ns: int) -> int:
        """One frame read on its own: add, update, stamp."""
        k = self.add(r_ns)
        self.update()
        return self.at(k, r_ns)

    def update(self) -> None:
        """Refit after the frames of one read were added."""
        self._refit()
        if self._fit is None or len(self._k) <= self.late_frames:
            return
        a, p = self._fit
        kk, rr = list(self._k)[-self.late_frames:], list(self._r)[-self.late_frames:]
        late = all(r - (a + p * k) > max(1.5 * p, 20e6) for k, r in zip(kk, rr))
        if late and rr[-1] - rr[0] >= 0.5 * (kk[-1] - kk[0]) * p:
            self.reset()
            self.reanchors += 1
            self._k.extend(kk)
            self._r.extend(rr)
            self._refit()

    def _refit(self) -> None:
        k, r = self._k, self._r
        n = len(k)
        if n >= self.min_points:
            line = _min_delay_line(list(k), list(r))
            if line is not None:
                self.period_ns = line[1]
                self._fit = line
                return
        p = self.period_ns
        if p is None or n == 0:
            self._fit = None
            return
        self._fit = (min(rv - p * kv for kv, rv in zip(k, r)), p)


def _min_delay_line(k: list, r: list) -> tuple[float, float] | None:
    """(a, P) of the line ``a + P k`` below all points minimising the mean residual: the lower
    convex hull's edge over the mean index (None when the hull gives no positive slope)."""
    hull: list[int] = []
    for i in range(len(k)):
        while len(hull) >= 2:
            i0, i1 = hull[-2], hull[-1]
            # drop i1 if it lies on or above the segment i0 -> i
            if (r[i1] - r[i0]) * (k[i] - k[i0]) >= (r[i] - r[i0]) * (k[i1] - k[i0]):
                hull.pop()
            else:
                break
        hull.append(i)
    if len(hull) < 2:
        return None
    mean_k = sum(k) / len(k)
    for i0, i1 in zip(hull, hull[1:]):
        if k[i1] >= mean_k:
            break
    p = (r[i1] - r[i0]) / (k[i1] - k[i0])
    if not p > 0:
        return None
    return r[i0] - p * k[i0], p


def _list_ports():
    from serial.tools import list_ports

    return list_ports.comports()


def _by_id_links() -> dict[str, str]:
    """Real device path -> its stable ``/dev/serial/by-id/`` link (Linux; {} elsewhere)."""
    out = {}
    d = BY_ID_DIR
    try:
        names = sorted(os.listdir(d))
    except OSError:
        return out
    for n in names:
        p = os.path.join(d, n)
        out.setdefault(os.path.realpath(p), p)
    return out


def usb_identity(info) -> dict | None:
    """What identifies a USB serial adapter across re-enumeration (None for a port without
    USB ids): VID, PID, serial number."""
    vid, pid = getattr(info, "vid", None), getattr(info, "pid", None)
    if vid is None and getattr(info, "serial_number", None) is None:
        return None
    return {"vid": vid, "pid": pid, "serial_number": getattr(info, "serial_number", None)}


def _same_adapter(a: dict | None, b: dict | None) -> bool:
    if not a or not b or (a.get("vid"), a.get("pid")) != (b.get("vid"), b.get("pid")):
        return False
    return not b.get("serial_number") or a.get("serial_number") == b.get("serial_number")


def _describe_identity(ident: dict) -> str:
    vid, pid = ident.get("vid"), ident.get("pid")
    ids = f"{vid:04x}:{pid:04x}" if isinstance(vid, int) and isinstance(pid, int) else "?"
    sn = ident.get("serial_number")
    return f"[{ids}{' serial ' + sn if sn else ''}]"


def find_adapter(identity: dict, ports, exclude: str | None = None) -> str | None:
    """The device path of the adapter with ``identity`` among ``ports`` (list_ports entries):
    the one with the same USB serial number (and VID:PID), or else the only one with that
    VID:PID when the adapter has no serial number. None when not (or not uniquely) found."""
    same_ids = [p for p in ports if getattr(p, "vid", None) == identity.get("vid")
                and getattr(p, "pid", None) == identity.get("pid")]
    sn = identity.get("serial_number")
    if sn:
        hits = [p for p in same_ids if getattr(p, "serial_number", None) == sn]
    else:
        hits = same_ids if len(same_ids) == 1 else []
    hits = [p for p in hits if p.device != exclude] or hits
    return hits[0].device if len(hits) == 1 else None


class GloveDevice(StreamDevice[GloveFrame]):
    """A glove on a serial port or pyserial URL. ``config``: a GloveConfig, or a port string
    with GloveConfig fields as keywords. Hardware hooks (for tests and the emulator):
    ``serial_class``, the pyserial class that opens device paths (default ``serial.Serial``);
    ``port_lister``, () -> list_ports entries used to find the adapter again (default
    ``serial.tools.list_ports.comports``)."""

    kind = "glove"

    def __init__(self, config: GloveConfig | str, *, serial_class=None, port_lister=None,
                 **settings) -> None:
        if isinstance(config, GloveConfig):
            cfg = make_config(GloveConfig, config, settings)
        else:
            cfg = make_config(GloveConfig, None, {"port": config, **settings})
        super().__init__(cfg.queue_size)
        self.config = cfg
        self._serial = None
        self._serial_class = serial_class
        self._port_lister = port_lister or _list_ports
        self.decoder = GloveDecoder()
        self.clock = FrameClock()
        self._seq = 0
        self._last_t_ns = 0
        # An unplug's gap, until the new link has shown when its first frame was sent: [last
        # stamp before the loss, next frame index, the old link's period, frames seen since,
        # earliest send time of the first new frame they imply]
        self._gap_from: list | None = None
        self._link_span: list | None = None
        self._prev_end: int | None = None     # stream offset one past the last accepted frame
        self._last_frame_t = time.monotonic()
        self._stall_since: float | None = None
        self.device_path: str = cfg.port      # where the glove is now (after a re-find)
        self.identity: dict | None = None     # USB ids of the adapter, found at open

    def __str__(self) -> str:
        return f"glove({self.port})"

    def _make_counters(self) -> GloveCounters:
        return GloveCounters()

    @property
    def port(self) -> str:
        return self.config.port

    @property
    def stalled(self) -> bool:
        return self._stall_since is not None

    @property
    def byte_order(self) -> str | None:
        """Firmware byte order detected from the stream (None before the first frame)."""
        return self.decoder.byte_order

    def describe(self) -> dict:
        d = {"kind": self.kind, "port": self.port, "baudrate": self.config.baudrate,
             "byte_order": self.byte_order}
        if self.device_path != self.port:
            d["device_path"] = self.device_path
        if self.identity:
            d["usb"] = {k: (f"{v:04x}" if isinstance(v, int) else v)
                        for k, v in self.identity.items()}
        if self.clock.period_ns:
            d["frame_period_s"] = self.clock.period_ns / 1e9
        return d

    # ---- serial ----------------------------------------------------------------------------------
    def _open_serial(self, path: str):
        """Open ``path`` without touching the board: modem lines set before the open (so the
        open itself does not pulse DTR/RTS), exclusive lock on POSIX device paths."""
        import serial  # pyserial

        cfg = self.config
        try:
            if "://" in path:
                ser = serial.serial_for_url(path, baudrate=cfg.baudrate,
                                            timeout=cfg.read_timeout_s, do_not_open=True)
            else:
                cls = self._serial_class or serial.Serial
                ser = cls(None, baudrate=cfg.baudrate, timeout=cfg.read_timeout_s)
                ser.port = path
                if cfg.exclusive and os.name == "posix":
                    ser.exclusive = True
            ser.dtr = cfg.dtr
            ser.rts = cfg.rts
            ser.open()
        except (serial.SerialException, ValueError, OSError) as e:
            if getattr(e, "errno", None) in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES) \
                    and "lock" in str(e):
                raise PortBusy(f"glove port {path!r} is busy: another program (a recording, "
                               f"glove-monitor?) has it open") from None
            raise DeviceNotFound(f"cannot open glove port {path!r}: {first_line(e)}") from None
        return ser

    def _connect(self):
        if self.identity and "://" not in self.port:
            return self._connect_adapter()
        return self._open_serial(self.device_path)

    def _connect_adapter(self):
        """(Re)open the USB adapter met at the first open, where the port list shows it now. A
        path that now belongs to another adapter (or to nothing the list knows) is not opened:
        a reconnect never takes over someone else's device."""
        try:
            ports = list(self._port_lister())
        except Exception as e:      # a broken scan: fall back to the path
            self.log.debug("%s: port scan failed: %s", self, first_line(e))
            return self._open_serial(self.device_path)
        real = os.path.realpath(self.device_path)
        here = [p for p in ports if p.device == self.device_path
                or os.path.realpath(p.device) == real]
        if here and _same_adapter(usb_identity(here[0]), self.identity):
            return self._open_serial(self.device_path)
        moved = find_adapter(self.identity, ports)
        if moved is None:
            raise DeviceNotFound(f"glove adapter {_describe_identity(self.identity)} is not "
                                 f"attached")
        ser = self._open_serial(moved)
        old, self.device_path = self.device_path, moved
        self.log_event("note", f"glove adapter {old} is now at {moved}")
        return ser

    def _remember_identity(self) -> None:
        if "://" in self.port or self.identity is not None:
            return
        try:
            real = os.path.realpath(self.device_path)
            for p in self._port_lister():
                if p.device == self.device_path or os.path.realpath(p.device) == real:
                    self.identity = usb_identity(p)
                    return
        except Exception as e:
            self.log.debug("%s: port scan failed: %s", self, first_line(e))

    def _open(self) -> None:
        self._serial = self._connect()
        self._remember_identity()
        self._restart_stream()

    def _restart_stream(self) -> None:
        """A fresh link: frame index continuity and timing are unknown again."""
        self._prev_end = None
        self.clock.reset()
        self._last_frame_t = time.monotonic()
        self._stall_since = None
        self._link_span = None

    def _close(self) -> None:
        s, self._serial = self._serial, None
        if s is not None:
            try:
                s.close()
            except Exception:
                pass

    def _run(self) -> None:
        import serial

        self._last_frame_t = time.monotonic()
        while not self._stop.is_set():
            try:
                ser = self._serial
                if ser is None:
                    raise serial.SerialException("port closed")
                data = ser.read(1)
                if data:
                    data += self._drain(ser)
            except (serial.SerialException, OSError) as e:   # I/O only: a bug is no unplug
                if self._stop.is_set():
                    return
                self.counters.read_errors += 1
                if not self._handle_loss(e):
                    return
                continue
            except Exception as e:
                if self._stop.is_set():
                    return
                self.log.error("%s: reader failed (a bug, not an unplug)", self, exc_info=True)
                self.log_event("error", f"glove reader failed: {type(e).__name__}: "
                                        f"{first_line(e)}")
                raise
            if data:
                self._ingest(data, time.monotonic_ns())
            else:
                # a read timed out: the line is quiet, so a frame held back until the next bytes
                # show it is not cut short (one ending in 0xFF, as its checksum's high byte is
                # 0xF0-0xFF: a third of the virtual glove's frames) has no overlapping frame
                # coming; else the last frame before a stop or stall waits for the next bytes
                self._publish_batch(self.decoder.release(), time.monotonic_ns())
            if not self._check_stall():
                return

    def _drain(self, ser) -> bytes:
        """Everything already received, without waiting. A device port says how much with
        ``in_waiting``; a pyserial URL (``socket://``) only says "something" (1), so it is
        read non-blocking in one large read instead of two bytes per loop."""
        if "://" not in self.device_path:
            waiting = ser.in_waiting
            return ser.read(waiting) if waiting else b""
        ser.timeout = 0
        try:
            return ser.read(1 << 16)
        finally:
            ser.timeout = self.config.read_timeout_s

    def _check_stall(self) -> bool:
        """Stall bookkeeping after each read. Returns False when the device ended."""
        cfg = self.config
        if not cfg.stall_timeout_s:
            return True
        now = time.monotonic()
        silent = now - self._last_frame_t
        if self._stall_since is None:
            if silent >= cfg.stall_timeout_s:
                self._stall_since = now
                self.counters.stalls += 1
                self.state = DeviceState.STALLED
                if self._gap_from is not None:   # what came before the stall tells it
                    self._settle_disconnect_gap()
                self.clock.reset()
                self._account_trailing()
                self.log_event("stall", f"glove on {self.device_path}: no frame for "
                                        f"{silent:.1f} s")
            return True
        if cfg.reconnect and cfg.stall_reconnect_s and now - self._stall_since >= cfg.stall_reconnect_s:
            return self._handle_loss(DeviceLost(f"no frame for {silent:.1f} s"))
        return True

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
        if self._stall_since is not None:
            self._stall_since = None
            if self.state is DeviceState.STALLED:
                self.state = DeviceState.STREAMING
            self.log.info("%s: frames again after a stall", self)
        self._last_frame_t = time.monotonic()
        ks = []
        for end in batch.end_offsets.tolist():
            start = end - FRAME_BYTES
            if self._prev_end is not None and start > self._prev_end:
                self._count_skipped(start - self._prev_end)
            self._prev_end = end
            ks.append(self.clock.add(t_ns))
            if self._link_span is None:
                self._link_span = [ks[-1], t_ns, ks[-1], t_ns]   # first and last (k, r) of the link
            else:
                self._link_span[2:] = [ks[-1], t_ns]
        self.clock.update()          # one fit per read: the frames of a burst share it
        for raw, k in zip(batch.raw, ks):
            # never step back behind the previous stamp (a re-anchor or a faster link)
            t = max(self.clock.at(k, t_ns), self._last_t_ns + 1)
            self._last_t_ns = t
            self._publish(GloveFrame(raw, t, self._seq, t_ns))
            self._seq += 1
        if self._gap_from is not None:
            self._track_disconnect_gap(ks, t_ns)

    def _link_period(self) -> float | None:
        """The frame period for a gap estimate: the clock's fit, unless the link's mean spacing
        (first to last frame, robust to the bursts that can tilt a short fit) disagrees with it
        by more than 5 %."""
        p = self.clock.period_ns
        sp = self._link_span
        if sp is None or sp[2] - sp[0] < 20:
            return p
        mean = (sp[3] - sp[1]) / (sp[2] - sp[0])
        return p if p and abs(p - mean) <= 0.05 * mean else mean

    GAP_FRAMES = 64
    """Frames of the new link after an unplug that the first frame's send time is taken over
    (1.6 s at 40 Hz): a busy host reads late for a while, and the minimum needs some frames
    read on time; more frames would multiply the period's error."""

    def _track_disconnect_gap(self, ks: list, r_ns: int) -> None:
        """Each new frame k received at r implies that the first frame after the reconnect,
        k0, left the glove no later than r - P (k - k0); the minimum over the first frames is
        free of the read delay and of a backlog burst read at once."""
        g = self._gap_from
        p = g[2] or self.clock.period_ns
        if not p:
            return
        for k in ks:
            t0 = r_ns - p * (k - g[1])
            g[4] = t0 if g[4] is None else min(g[4], t0)
            g[3] += 1
        if g[3] >= self.GAP_FRAMES:
            self._settle_disconnect_gap()

    def _settle_disconnect_gap(self) -> None:
        """Count the frames missed between the last frame before a loss and the first one after
        the reconnect: the last stamp from the frame clock, the first from the new link's first
        frames (``_track_disconnect_gap``), over the old link's period. The glove's frames
        carry no counter, so this is an estimate (docs/session-format.md gives its error);
        logged as a note, the recorder reports the loss."""
        t_last, _, p, _, t_next = self._gap_from
        self._gap_from = None
        p = p or self.clock.period_ns        # the old link's fit rests on more frames
        if not p or t_next is None:
            return
        n = frames_missed(t_last, int(t_next), p)
        if n:
            self.counters.frames_disconnected += n
            self.log_event("note", f"glove: ~{n} frames missed while disconnected "
                                   f"({(t_next - t_last) / 1e9:.2f} s at {1e9 / p:.1f} Hz)")

    def _count_skipped(self, skipped: int) -> None:
        """Bytes skipped between two frames (or after the last one): a resync, and the frames
        that went missing with them (a ``gap`` event)."""
        c = self.counters
        c.resyncs += 1
        lost = infer_lost_frames(skipped)
        if lost:
            c.frames_lost += lost
            self.clock.skip(lost)
            self.log_event("gap", f"glove: {lost} frames lost on the wire "
                                  f"({skipped} bytes skipped)")

    def _account_trailing(self) -> None:
        """Frames lost after the last good one are only seen when the stream goes quiet (a
        stall), is lost or is closed: count the bytes skipped since the last frame."""
        if self._prev_end is None:
            return
        done = self.decoder.stats.bytes_in - self.decoder.buffered
        if done > self._prev_end:
            self._count_skipped(done - self._prev_end)
            self._prev_end = done
        self.counters.bytes_skipped = self.decoder.stats.bytes_skipped

    def close(self) -> None:
        self.stop()
        if self.state is not DeviceState.CLOSED and self._thread is None:
            self._account_trailing()     # not a frame cut by the close itself (still buffered)
            if self._gap_from is not None:   # closed before the new link's fit settled
                self._settle_disconnect_gap()
        super().close()

    def _handle_loss(self, exc: BaseException) -> bool:
        """Called after a read error. Returns True to keep running (reconnected)."""
        msg = f"glove on {self.device_path} lost: {first_line(exc)}"
        self._close()
        if not self.config.reconnect:
            self._fail(DeviceError(msg))
            return False
        self.log_event("lost", f"{msg}; reconnecting every {self.config.reconnect_interval_s:g} s")
        # A frame cut by the unplug can never complete; one held back is released. (Bytes
        # skipped at the unplug are not frames lost on the wire: the reconnect gap covers them.)
        self._publish_batch(self.decoder.flush(), time.monotonic_ns())
        self._prev_end = None
        if self._gap_from is not None:      # lost again before the last gap could settle
            self._settle_disconnect_gap()
        if self._seq and not isinstance(exc, DeviceLost):
            # an I/O error (unplug), not a stall: a silent firmware sent nothing to miss
            self._gap_from = [self._last_t_ns, self.clock.k + 1, self._link_period(), 0, None]
        ser = self._reconnect(self._connect, self.config.reconnect_interval_s, f"glove on {self.port}")
        if ser is None:
            return False
        self._serial = ser
        self._restart_stream()
        return True

    @staticmethod
    def discover() -> list[dict]:
        """Candidate serial ports with their USB ids and stable ``/dev/serial/by-id/`` link
        (does not open them)."""
        links = _by_id_links()
        out = []
        for p in _list_ports():
            out.append({"kind": "serial", "device": p.device, "description": p.description,
                        "vid": f"{p.vid:04x}" if p.vid is not None else None,
                        "pid": f"{p.pid:04x}" if p.pid is not None else None,
                        "serial_number": p.serial_number, "manufacturer": p.manufacturer,
                        "location": getattr(p, "location", None), "hwid": p.hwid,
                        "by_id": links.get(os.path.realpath(p.device))})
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
        if self.emulator.unplugged:         # vg.unplug(): not back before vg.replug()
            raise DeviceNotFound("the virtual glove is unplugged")
        path = self.emulator.open()
        self.device_path = path
        if self._serial_class is None:
            # a pty carries no modem lines: the emulator's serial class hands DTR/RTS to it
            self._serial_class = self.emulator.serial_class()
        try:
            ser = self._open_serial(path)
        except DeviceNotFound as e:
            raise DeviceNotFound(f"cannot open the virtual glove: {e}") from None
        self.emulator.start()   # after the port is open, so frame 0 is not flushed away
        return ser

    def _remember_identity(self) -> None:
        pass

    def _close(self) -> None:
        super()._close()
        self.emulator.stop()

    def describe(self) -> dict:
        d = super().describe()
        d.update(emulated=True, device_path=self.emulator.path, pattern=self.emulator.config.pattern,
                 rate_hz=self.emulator.config.rate_hz)
        return d
