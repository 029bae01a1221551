"""The glove device over real serial paths: pty (virtual glove), socket://, loop://."""
from __future__ import annotations

import logging
import socket
import threading
import time

import numpy as np
import pytest

from drivers.device import DeviceError, DeviceLost, DeviceNotFound, DeviceState
from drivers.glove import EmulatedGlove, GloveDevice
from drivers.sources import open_glove
from drivers.glove_codec import encode_frames
from drivers.glove_patterns import read_stamp
from drivers.virtual_glove import VirtualGlove, VirtualGloveConfig, effective_rate


def _collect(dev, n, timeout):
    frames, t_end = [], time.monotonic() + timeout
    while len(frames) < n and time.monotonic() < t_end:
        try:
            frames.append(dev.read(timeout=0.5))
        except TimeoutError:
            continue
    return frames


def test_five_seconds_of_virtual_glove_through_pyserial_without_loss():
    cfg = VirtualGloveConfig(rate_hz=40.0, duration_s=5.0)
    expected = int(round(cfg.duration_s * cfg.rate_hz))
    vg = VirtualGlove(cfg)
    dev = GloveDevice(vg.open())
    dev.start()
    with vg:
        try:
            frames = _collect(dev, expected, timeout=12.0)
            assert vg.wait(5.0)
            time.sleep(0.2)
            frames += dev.read_available()
        finally:
            dev.close()
    assert len(frames) == expected == vg.stats.frames_sent
    np.testing.assert_array_equal(read_stamp(np.stack([f.raw for f in frames])), np.arange(expected))
    assert [f.seq for f in frames] == list(range(expected))
    c = dev.counters
    assert (c.checksum_errors, c.bytes_skipped, c.dropped, c.read_errors) == (0, 0, 0, 0)
    t = np.array([f.t_host_ns for f in frames]) / 1e9
    assert (np.diff(t) > 0).all()
    # Paced at the requested rate within the 921600-baud budget (~39.9 Hz).
    rate = (expected - 1) / (t[-1] - t[0])
    assert rate == pytest.approx(effective_rate(40.0), rel=0.1)
    # The virtual glove's frames decode to its own signal, bit-exact.
    np.testing.assert_array_equal(frames[17].raw, vg.frame(17))


def test_the_last_frame_before_the_line_goes_quiet_is_not_held_back():
    """A frame ending in 0xFF (its checksum's high byte; a third of the press pattern's
    frames) could begin an overlapping frame, so the decoder holds it until the next bytes; a
    quiet line releases it: the glove's last frame arrives without the next, and no stall."""
    from drivers.glove_codec import encode_frame

    probe = VirtualGlove(VirtualGloveConfig(rate_hz=200.0))
    n = next(i + 1 for i in range(5, 400) if encode_frame(probe.frame(i))[-1] == 0xFF)
    vg = VirtualGlove(VirtualGloveConfig(rate_hz=200.0, baudrate=0, frames=n))
    dev = GloveDevice(vg.open(), stall_timeout_s=5.0).start()
    with vg:
        try:
            frames = _collect(dev, n, timeout=3.0)
        finally:
            dev.close()
    assert len(frames) == n and dev.counters.stalls == 0
    np.testing.assert_array_equal(frames[-1].raw, vg.frame(n - 1))


def test_faults_lose_only_the_corrupted_frames():
    cfg = VirtualGloveConfig(rate_hz=200.0, baudrate=0, frames=300,
                             faults=("noise", "bitflip", "truncate", "text"), fault_rate=0.2,
                             byte_order="big", seed=3)
    vg = VirtualGlove(cfg)
    dev = GloveDevice(vg.open()).start()
    with vg:
        try:
            assert vg.wait(10)
            time.sleep(0.3)
            frames = dev.read_available()
        finally:
            dev.close()
    stamps = read_stamp(np.stack([f.raw for f in frames]))
    assert (np.diff(stamps) > 0).all()                 # in order, no duplicates
    assert len(frames) == 300 - vg.stats.faulty_frames
    assert vg.stats.faulty_frames > 0
    assert dev.counters.checksum_errors >= vg.stats.faults["bitflip"]
    assert dev.counters.bytes_skipped > 0
    assert dev.byte_order == "big"


def test_latest_is_non_blocking_and_queue_drops_are_counted():
    with VirtualGlove(rate_hz=200.0, baudrate=0) as vg:
        dev = GloveDevice(vg.path, queue_size=8)
        assert dev.latest() is None
        dev.start()
        time.sleep(0.6)      # nobody consumes: the bounded queue overflows
        t = time.perf_counter()
        fr = dev.latest()
        assert time.perf_counter() - t < 0.05
        assert fr is not None and fr.raw.shape == (24, 48)
        dev.close()
    assert dev.counters.dropped > 0
    assert dev.counters.dropped + 8 >= dev.counters.frames - 1


def test_unplug_reports_a_clear_error_without_hanging():
    vg = VirtualGlove(rate_hz=40.0)
    vg.start()
    dev = GloveDevice(vg.path).start()
    assert dev.read(timeout=3.0) is not None
    vg.stop()                           # the "cable" is pulled
    t = time.monotonic()
    with pytest.raises(DeviceLost, match="lost"):
        while True:
            dev.read(timeout=3.0)
    assert time.monotonic() - t < 5.0
    assert dev.state is DeviceState.LOST
    assert dev.counters.read_errors >= 1
    dev.close()


def test_missing_port_is_a_clear_error():
    with pytest.raises(DeviceNotFound, match="/dev/ttyNOPE"):
        GloveDevice("/dev/ttyNOPE").open()
    with pytest.raises(DeviceNotFound):
        GloveDevice("nonsense://x").open()


def test_read_before_start_is_an_error():
    dev = GloveDevice("loop://")
    dev.open()
    with pytest.raises(DeviceError, match="not streaming"):
        dev.read(timeout=0.1)
    dev.close()


def test_loop_url():
    dev = GloveDevice("loop://").start()
    raw = np.random.default_rng(0).integers(0, 4096, (3, 24, 48)).astype(np.uint16)
    dev._serial.write(b"boot\r\n" + encode_frames(raw, "big"))
    got = _collect(dev, 3, timeout=3.0)
    dev.close()
    np.testing.assert_array_equal(np.stack([f.raw for f in got]), raw)


class _TcpGlove:
    """A WiFi-bridge stand-in: a TCP server on loopback that streams frames to one client."""

    def __init__(self, port: int = 0):
        self.srv = socket.socket()
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", port))
        self.srv.listen(1)
        self.port = self.srv.getsockname()[1]
        self.stop = threading.Event()
        self.conn = None
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        self.srv.settimeout(5)
        try:
            conn, _ = self.srv.accept()
        except OSError:
            return
        self.conn = conn
        with conn:
            i = 0
            while not self.stop.is_set():
                raw = np.full((24, 48), i % 4096, np.uint16)
                try:
                    conn.sendall(encode_frames(raw, "big"))
                except OSError:
                    return
                i += 1
                self.sent = i
                time.sleep(0.01)

    def close(self):
        self.stop.set()
        if self.conn is not None:
            try:
                self.conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self.thread.join(5)
        self.srv.close()


def test_socket_url_and_automatic_reconnect():
    server = _TcpGlove()
    port = server.port
    dev = GloveDevice(f"socket://127.0.0.1:{port}", reconnect=True, reconnect_interval_s=0.1)
    dev.start()
    try:
        first = _collect(dev, 10, timeout=5.0)
        assert len(first) == 10
        server.close()                       # bridge reboots
        deadline = time.monotonic() + 10
        while dev.state is not DeviceState.RECONNECTING and time.monotonic() < deadline:
            time.sleep(0.05)
        assert dev.state is DeviceState.RECONNECTING
        server = _TcpGlove(port)
        dev.read_available()
        again = _collect(dev, 10, timeout=8.0)
        assert len(again) == 10
        assert dev.counters.reconnects == 1
        assert any(kind == "reconnect" for _, kind, _ in dev.events)
        assert again[-1].seq > first[-1].seq   # sequence numbers continue
    finally:
        dev.close()
        server.close()


def test_open_glove_emulated_describes_itself():
    dev = open_glove("emulated", emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0))
    with dev:
        dev.start()
        fr = dev.read(timeout=3.0)
        assert fr.raw.dtype == np.uint16
        d = dev.describe()
        assert d["emulated"] and d["byte_order"] == "little" and d["device_path"].startswith("/dev/")
    assert dev.state is DeviceState.CLOSED


def test_discover_lists_ports_as_dicts():
    ports = GloveDevice.discover()
    assert isinstance(ports, list)
    for p in ports:
        assert {"device", "description", "vid", "pid"} <= set(p)


def _records(caplog, logger="drivers.glove"):
    return [(r.levelno, r.getMessage()) for r in caplog.records if r.name == logger]


def test_lifecycle_is_logged_open_unplug_reconnect_close(caplog):
    """A virtual glove over a pty: opened, unplugged (the pty closed under the reader),
    reconnected (a new pty), closed; each step is one log record of drivers.glove, beside the
    events the recorder copies into the session."""
    dev = EmulatedGlove(emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0),
                        reconnect=True, reconnect_interval_s=0.05)
    with caplog.at_level(logging.INFO, logger="drivers.glove"):
        dev.start()
        try:
            assert dev.read(timeout=3.0) is not None
            first_path = dev.emulator.path
            dev.emulator.stop()                      # the "cable" is pulled
            deadline = time.monotonic() + 10
            while dev.counters.reconnects < 1 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert dev.counters.reconnects == 1
            dev.read_available()
            assert dev.read(timeout=3.0) is not None     # streaming again
        finally:
            dev.close()
    recs = _records(caplog)
    text = [m for _, m in recs]
    assert any(m.startswith("glove(emulated") and m.endswith(": open") for m in text), text
    lost = [(lvl, m) for lvl, m in recs if ": lost: " in m]
    assert lost and lost[0][0] == logging.WARNING and "reconnecting" in lost[0][1]
    assert first_path in lost[0][1]
    rec = [(lvl, m) for lvl, m in recs if ": reconnect: " in m]
    assert len(rec) == 1 and rec[0][0] == logging.INFO
    assert any(": closed (" in m and "reconnects 1" in m for m in text), text
    assert all("\n" not in m for m in text)
    # the event log the recorder copies is still kept
    kinds = [k for _, k, _ in dev.events]
    assert "lost" in kinds and "reconnect" in kinds


def test_a_lost_glove_without_reconnect_logs_a_warning(caplog):
    vg = VirtualGlove(rate_hz=40.0)
    vg.start()
    dev = GloveDevice(vg.path)
    with caplog.at_level(logging.INFO, logger="drivers.glove"):
        dev.start()
        assert dev.read(timeout=3.0) is not None
        vg.stop()
        with pytest.raises(DeviceLost):
            while True:
                dev.read(timeout=3.0)
        dev.close()
    warn = [m for lvl, m in _records(caplog) if lvl == logging.WARNING]
    assert any(m.startswith(f"glove({vg.path}): lost: ") for m in warn), warn


def test_queue_drops_are_logged_once_per_interval(caplog):
    with caplog.at_level(logging.WARNING, logger="drivers.glove"):
        with VirtualGlove(rate_hz=200.0, baudrate=0) as vg:
            dev = GloveDevice(vg.path, queue_size=8).start()
            time.sleep(0.6)            # nobody consumes: the bounded queue overflows
            dev.close()
    drops = [m for lvl, m in _records(caplog) if ": drop: " in m]
    assert dev.counters.dropped > 0 and 1 <= len(drops) <= 3, drops
    # the lines add up to the counter (the last one is written at close)
    assert sum(int(m.split(": drop: ")[1].split()[0]) for m in drops) == dev.counters.dropped
