"""Serial gloves on real USB adapters (issue 14): exclusive open, no board reset on open,
stall detection, re-finding an adapter under a new name, I/O errors only as device loss,
fitted timestamps and frames lost on the wire. All over a real pty with the virtual glove;
only the hardware layer (modem-line ioctl a pty cannot carry, the USB port list) is faked."""
from __future__ import annotations

import subprocess
import time
from types import SimpleNamespace

import numpy as np
import pytest

from drivers import glove as glove_mod
from drivers.device import DeviceError, DeviceState
from drivers.glove import EmulatedGlove, FrameClock, GloveDevice, find_adapter, infer_lost_frames
from drivers.glove_patterns import read_stamp, stamp


def stamp_frame(i):
    return stamp(np.zeros((24, 48), np.uint16), i)
from drivers.glove_spec import FRAME_BYTES
from drivers.virtual_glove import VirtualGlove, VirtualGloveConfig
from helpers import CAPTURE, REPO, assert_one_line_error, run_capture


def _wait(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def _read_n(dev, n, timeout=10.0):
    out, end = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        try:
            out.append(dev.read(timeout=0.5))
        except TimeoutError:
            pass
    return out


# ---- 1. exclusive open ------------------------------------------------------------------------
def test_a_second_program_on_the_same_port_gets_port_busy():
    """Two real processes on one pty: the first glove-monitor keeps the port, the second exits
    with one line saying the port is busy (today it opens too and steals frames)."""
    with VirtualGlove(rate_hz=40.0) as vg:
        first = subprocess.Popen(CAPTURE + ["glove-monitor", vg.path, "--seconds", "8"],
                                 cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True)
        try:
            line = first.stdout.readline()          # one status line: it has the port open
            assert "frames" in line, line + first.stderr.read()
            second = run_capture("glove-monitor", vg.path, "--seconds", "1", timeout=60)
            assert_one_line_error(second)
            assert "busy" in second.stderr, second.stderr
            out, err = first.communicate(timeout=60)
            assert first.returncode == 0, err
        finally:
            if first.poll() is None:
                first.kill()
                first.wait()


def test_exclusive_can_be_switched_off():
    with VirtualGlove(rate_hz=100.0, baudrate=0) as vg:
        a = GloveDevice(vg.path).start()
        try:
            with pytest.raises(DeviceError, match="busy"):
                GloveDevice(vg.path).open()
            b = GloveDevice(vg.path, exclusive=False)   # the lock is advisory: a non-locking
            b.open()                                      # open is not refused
            b.close()
        finally:
            a.close()


# ---- 2. no reset on open ----------------------------------------------------------------------
def test_default_open_keeps_dtr_low_and_does_not_reset_the_board():
    with VirtualGlove(rate_hz=200.0, baudrate=0) as vg:
        _wait(lambda: vg.stats.frames_sent >= 100)
        dev = GloveDevice(vg.path, serial_class=vg.serial_class()).start()
        try:
            frames = _read_n(dev, 20)
        finally:
            dev.close()
        assert len(frames) == 20
        assert vg.stats.resets == 0 and not vg.dtr and not vg.rts
        stamps = [read_stamp(f.raw) for f in frames]
        assert stamps[0] >= 20                        # the board kept running: no restart at 0
        assert stamps == list(range(stamps[0], stamps[0] + 20))


def test_asserting_dtr_on_open_resets_the_board():
    cfg = VirtualGloveConfig(rate_hz=200.0, baudrate=0, boot_s=0.1)
    with VirtualGlove(cfg) as vg:
        _wait(lambda: vg.stats.frames_sent >= 100)
        dev = GloveDevice(vg.path, serial_class=vg.serial_class(), dtr=True).start()
        try:
            frames = _read_n(dev, 40)
        finally:
            dev.close()
        assert vg.stats.resets == 1 and vg.dtr
        stamps = [int(read_stamp(f.raw)) for f in frames]
        assert 0 in stamps, stamps                    # rebooted: the index starts again
        i0 = stamps.index(0)
        assert i0 <= 3, stamps                        # (after a frame or two in flight)
        assert stamps[i0:i0 + 20] == list(range(20))


def test_the_emulated_glove_sees_the_modem_lines_too():
    dev = EmulatedGlove(emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0), dtr=True)
    dev.start()
    try:
        assert dev.read(timeout=5.0) is not None
        assert dev.emulator.stats.resets == 1
    finally:
        dev.close()
    dev = EmulatedGlove(emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0))
    dev.start()
    try:
        assert dev.read(timeout=5.0) is not None
        assert dev.emulator.stats.resets == 0
    finally:
        dev.close()


# ---- 3. stall detection -----------------------------------------------------------------------
def test_a_silent_glove_is_a_stall_event_and_a_visible_state():
    with VirtualGlove(rate_hz=100.0, baudrate=0) as vg:
        dev = GloveDevice(vg.path, stall_timeout_s=0.3).start()
        try:
            assert dev.read(timeout=5.0) is not None
            vg.stall(1.5)
            assert _wait(lambda: dev.counters.stalls == 1, 5.0)
            assert dev.state is DeviceState.STALLED and dev.stalled
            assert dev.status()["state"] == "stalled" and dev.status()["stalls"] == 1
            assert _wait(lambda: dev.state is DeviceState.STREAMING, 5.0)
            dev.read_available()
            assert dev.read(timeout=5.0) is not None
        finally:
            dev.close()
    stalls = [d for _, k, d in dev.events if k == "stall"]
    assert len(stalls) == 1 and "no frame for" in stalls[0]
    assert dev.counters.reconnects == 0 and vg.stats.stalls == 1


def test_a_persistent_stall_reconnects():
    with VirtualGlove(rate_hz=100.0, baudrate=0) as vg:
        dev = GloveDevice(vg.path, stall_timeout_s=0.2, stall_reconnect_s=0.3, reconnect=True,
                          reconnect_interval_s=0.05).start()
        try:
            assert dev.read(timeout=5.0) is not None
            vg.stall(3.0)
            assert _wait(lambda: dev.counters.reconnects >= 1, 8.0)
            dev.read_available()
            assert dev.read(timeout=8.0) is not None     # frames again after the stall
        finally:
            dev.close()
    kinds = [k for _, k, _ in dev.events]
    assert kinds.index("stall") < kinds.index("lost") < kinds.index("reconnect")


# ---- 4. re-find the adapter; only I/O errors are a loss ---------------------------------------


def test_the_adapter_is_found_again_under_a_new_name():
    vg = VirtualGlove(rate_hz=100.0, baudrate=0)
    vg.start()
    first = vg.path
    dev = GloveDevice(first, reconnect=True, reconnect_interval_s=0.05,
                      port_lister=vg.usb_ports("VG000123", "CP2102")).start()
    try:
        assert dev.read(timeout=5.0) is not None
        assert dev.identity == {"vid": 0x10C4, "pid": 0xEA60, "serial_number": "VG000123"}
        vg.unplug()
        assert _wait(lambda: dev.state is DeviceState.RECONNECTING, 5.0)
        second = vg.replug(new_path=True)
        assert second != first
        assert _wait(lambda: dev.counters.reconnects == 1, 10.0)
        assert dev.device_path == second
        dev.read_available()
        assert dev.read(timeout=5.0) is not None
    finally:
        dev.close()
        vg.stop()
    assert vg.stats.unplugs == 1 and vg.stats.replugs == 1
    assert any(k == "note" and second in d for _, k, d in dev.events)


def test_find_adapter_matches_serial_number_then_a_unique_vid_pid():
    P = lambda dev, sn, vid=0x0403, pid=0x6001: SimpleNamespace(device=dev, vid=vid, pid=pid,
                                                                serial_number=sn)
    ports = [P("/dev/ttyUSB1", "A"), P("/dev/ttyUSB2", "B"), P("/dev/ttyACM0", None, 1, 2)]
    assert find_adapter({"vid": 0x0403, "pid": 0x6001, "serial_number": "B"}, ports) == "/dev/ttyUSB2"
    assert find_adapter({"vid": 0x0403, "pid": 0x6001, "serial_number": "C"}, ports) is None
    # no serial number: only an unambiguous VID:PID is the same adapter
    assert find_adapter({"vid": 1, "pid": 2, "serial_number": None}, ports) == "/dev/ttyACM0"
    assert find_adapter({"vid": 0x0403, "pid": 0x6001, "serial_number": None}, ports) is None


def test_a_bug_in_the_reader_is_an_error_not_an_unplug():
    """A TypeError inside the read loop must end the device with that error, not be taken
    for an unplug and turned into a reconnect loop."""
    import serial

    class Buggy(serial.Serial):
        def read(self, size=1):
            raise TypeError("unsupported operand type(s)")

    with VirtualGlove(rate_hz=100.0, baudrate=0) as vg:
        dev = GloveDevice(vg.path, reconnect=True, reconnect_interval_s=0.05,
                          serial_class=Buggy).start()
        try:
            assert _wait(lambda: dev.state is DeviceState.LOST, 5.0)
            with pytest.raises(DeviceError, match="unsupported operand"):
                dev.read(timeout=1.0)
        finally:
            dev.close()
    assert isinstance(dev.error, TypeError)
    assert dev.counters.reconnects == 0 and dev.counters.read_errors == 0
    assert any(k == "error" and "TypeError" in d for _, k, d in dev.events)


def test_devices_shows_the_stable_by_id_path(tmp_path, monkeypatch, capsys):
    tty = tmp_path / "ttyUSB7"
    tty.write_text("")
    by_id = tmp_path / "by-id"
    by_id.mkdir()
    link = by_id / "usb-Silicon_Labs_CP2102_VG000123-if00-port0"
    link.symlink_to(tty)
    monkeypatch.setattr(glove_mod, "BY_ID_DIR", str(by_id))
    monkeypatch.setattr(glove_mod, "_list_ports", lambda: [SimpleNamespace(
        device=str(tty), description="CP2102", vid=0x10C4, pid=0xEA60, serial_number="VG000123",
        manufacturer="Silicon Labs", location="1-1", hwid="USB VID:PID=10C4:EA60")])
    found = GloveDevice.discover()
    assert found[0]["by_id"] == str(link) and found[0]["serial_number"] == "VG000123"
    from capture.commands import devices

    monkeypatch.setattr(devices, "discover_all", lambda: {"serial": found, "cameras": []})
    devices.run(SimpleNamespace(json=False))
    out = capsys.readouterr().out
    assert str(link) in out and str(tty) in out
    from drivers.sources import SOURCES

    assert SOURCES["serial"].choice(found[0])[1] == str(link)


# ---- 5. fitted timestamps ---------------------------------------------------------------------
def test_frame_clock_removes_jitter_and_backlog_bursts():
    P, lat = 25_000_000, 3_000_000       # 40 Hz; a fixed 3 ms least delay
    rng = np.random.default_rng(1)
    k = np.arange(600)
    sent = 10**12 + k * P
    r = sent + lat + rng.exponential(2e6, k.size).astype(np.int64)
    r[300:320] = r[320]                  # a host stall: 20 frames read at once, late
    clock = FrameClock()
    stamps = []
    j = 0
    while j < k.size:                   # one read per frame, the burst in one read
        n = 20 if j == 300 else 1
        ks = [clock.add(int(r[j + m])) for m in range(n)]
        clock.update()
        stamps += [clock.at(kk, int(r[j + m])) for m, kk in enumerate(ks)]
        j += n
    stamps = np.array(stamps)
    assert (stamps <= r).all()
    err = stamps[40:] - (sent[40:] + lat)
    assert np.abs(err).max() < 1.5e6, np.abs(err).max()     # raw jitter is up to ~15 ms
    assert abs(clock.period_ns - P) < 0.01 * P
    assert np.abs(r[300:320] - sent[300:320] - lat).max() > 20 * P // 2   # the burst was late
    assert clock.reanchors == 0


def test_frame_clock_reanchors_after_a_firmware_pause_and_counts_lost_frames():
    P = 10_000_000
    clock = FrameClock()
    t = [10**12 + i * P for i in range(100)]
    stamps = [clock.stamp(x) for x in t]
    assert stamps[-1] == t[-1] and abs(clock.period_ns - P) < 1
    clock.skip(2)                        # two frames lost on the wire: index moves on
    s = clock.stamp(t[-1] + 3 * P)
    assert abs(s - (t[-1] + 3 * P)) < P / 100
    # firmware pause of 1 s, nothing lost: frames late at the normal spacing -> re-anchor
    base = t[-1] + 3 * P + 10**9
    late = [clock.stamp(base + i * P) for i in range(20)]
    assert clock.reanchors == 1
    assert abs(late[-1] - (base + 19 * P)) < P / 100


def test_frames_carry_the_raw_receive_time_beside_the_fitted_stamp():
    with VirtualGlove(rate_hz=200.0, baudrate=0) as vg:
        dev = GloveDevice(vg.path).start()
        try:
            frames = _read_n(dev, 100)
        finally:
            dev.close()
    t = np.array([f.t_host_ns for f in frames])
    r = np.array([f.t_receive_ns for f in frames])
    assert len(frames) == 100 and (np.diff(t) > 0).all()
    assert (t <= r + 1_000).all()        # a stamp is never after the frame arrived
    assert dev.clock.period_ns is not None


def test_socket_bursts_are_spread_at_the_frame_period():
    """A WiFi bridge (socket://) delivers frames in bursts: 4 frames every 40 ms for a 100 Hz
    glove. The old stamp spaced frames of one burst at the serial line rate (25 ms apart, wrong
    for a socket); the fitted stamp spaces them at the frame period."""
    import socket
    import threading

    from drivers.glove_codec import encode_frames

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    n_bursts, per = 60, 4
    raw = np.zeros((n_bursts * per, 24, 48), np.uint16)
    for i in range(raw.shape[0]):
        raw[i] = stamp_frame(i)
    data = encode_frames(raw)
    fb = FRAME_BYTES * per

    started = threading.Event()

    def serve():
        conn, _ = srv.accept()
        # pyserial's socket:// open() discards whatever already arrived (reset_input_buffer):
        # send once the device is streaming, or the first burst can vanish in that race
        started.wait(10)
        t0 = time.monotonic()
        for b in range(n_bursts):
            time.sleep(max(0.0, t0 + b * 0.04 - time.monotonic()))
            conn.sendall(data[b * fb:(b + 1) * fb])
        time.sleep(0.5)
        conn.close()

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    dev = GloveDevice(f"socket://127.0.0.1:{port}").start()
    started.set()
    try:
        frames = _read_n(dev, n_bursts * per, timeout=20.0)
    finally:
        dev.close()
        th.join(5)
        srv.close()
    assert len(frames) == n_bursts * per
    t = np.array([f.t_host_ns for f in frames], dtype=np.int64)
    r = np.array([f.t_receive_ns for f in frames], dtype=np.int64)
    idx = np.array([read_stamp(f.raw) for f in frames])
    assert (idx == np.arange(idx.size)).all()
    inside = (idx[:-1] % per != per - 1) & (idx[:-1] >= 40)   # pairs within one burst
    assert np.median(np.diff(r)[inside]) < 5e6       # the bursts really arrive bunched
    d = np.diff(t)[inside]
    assert 7e6 < np.median(d) < 13e6, np.median(d)   # spread at ~10 ms
    assert abs(dev.clock.period_ns - 10e6) < 2e6


# ---- 6. frames lost on the wire ---------------------------------------------------------------
def test_infer_lost_frames_from_skipped_bytes():
    assert infer_lost_frames(0) == 0 and infer_lost_frames(40) == 0        # noise, debug text
    assert infer_lost_frames(FRAME_BYTES) == 1 and infer_lost_frames(2 * FRAME_BYTES) == 2
    assert infer_lost_frames(FRAME_BYTES - 5) == 1                       # a cut frame


@pytest.mark.parametrize("byte_order", ["little", "big"])
def test_injected_corruptions_are_counted_exactly_as_frames_lost(byte_order):
    cfg = VirtualGloveConfig(rate_hz=300.0, baudrate=0, frames=900, corrupt_fraction=0.05,
                             seed=7, byte_order=byte_order)
    vg = VirtualGlove(cfg)
    dev = GloveDevice(vg.open(), queue_size=5000).start()
    vg.start()
    try:
        assert vg.wait(30.0)
        _wait(lambda: dev.counters.frames + dev.counters.frames_lost >= 900, 10.0)
        frames = dev.read_available()
    finally:
        dev.close()          # a loss after the last good frame is counted here at the latest
        vg.stop()
    c = dev.counters
    assert vg.stats.frames_corrupted > 20
    assert c.frames_lost == vg.stats.frames_corrupted
    assert c.frames + c.frames_lost == vg.stats.frames_sent == 900
    assert c.dropped == 0
    got = {read_stamp(f.raw) for f in frames}
    assert len(set(range(900)) - got) == c.frames_lost
    gaps = [d for _, k, d in dev.events if k == "gap"]
    assert sum(int(d.split("glove: ")[1].split()[0]) for d in gaps) == c.frames_lost
    assert all("frames lost on the wire" in d and "bytes skipped" in d for d in gaps)
    assert c.resyncs == len(gaps)
    assert c.to_dict()["frames_lost"] == c.frames_lost


def test_an_unplugged_emulated_glove_stays_away_until_replugged():
    dev = EmulatedGlove(emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0),
                        reconnect=True, reconnect_interval_s=0.05)
    dev.start()
    try:
        before = read_stamp(dev.read(timeout=5.0).raw)
        first = dev.emulator.path
        dev.emulator.unplug()
        assert _wait(lambda: dev.state is DeviceState.RECONNECTING, 5.0)
        time.sleep(0.3)
        assert dev.state is DeviceState.RECONNECTING and dev.counters.reconnects == 0
        second = dev.emulator.replug(new_path=True)
        assert second != first
        assert _wait(lambda: dev.counters.reconnects == 1, 10.0)
        dev.read_available()
        after = read_stamp(dev.read(timeout=5.0).raw)
    finally:
        dev.close()
    st = dev.emulator.stats
    assert st.unplugs == 1 and st.replugs == 1 and st.frames_unplugged > 0
    assert after > before + st.frames_unplugged - 1      # the glove ran on while unplugged


def test_a_reconnect_never_takes_over_another_adapter_at_the_old_name():
    """The old path now belongs to another adapter (another serial number): the reconnect
    waits for ours instead of opening it, then finds ours under its new name."""
    def usb(path, sn):
        return SimpleNamespace(device=path, vid=0x10C4, pid=0xEA60, serial_number=sn,
                               description="CP2102", manufacturer="", location="", hwid="")

    vg = VirtualGlove(rate_hz=100.0, baudrate=0)
    vg.start()
    ports = {"now": [usb(vg.path, "OURS")]}
    dev = GloveDevice(vg.path, reconnect=True, reconnect_interval_s=0.05, stall_timeout_s=0.2,
                      stall_reconnect_s=0.2, port_lister=lambda: ports["now"]).start()
    ours = None
    try:
        assert dev.read(timeout=5.0) is not None
        ports["now"] = [usb(vg.path, "SOMEONE ELSE")]    # the name now is another adapter
        vg.stall(60.0)
        assert _wait(lambda: dev.state is DeviceState.RECONNECTING, 5.0)
        time.sleep(0.5)
        assert dev.counters.reconnects == 0 and dev.device_path == vg.path
        ours = VirtualGlove(rate_hz=100.0, baudrate=0)
        ours.start()
        ports["now"] = [usb(vg.path, "SOMEONE ELSE"), usb(ours.path, "OURS")]
        assert _wait(lambda: dev.counters.reconnects == 1, 10.0)
        assert dev.device_path == ours.path
        dev.read_available()
        assert dev.read(timeout=5.0) is not None
    finally:
        dev.close()
        vg.stop()
        if ours is not None:
            ours.stop()


def test_frames_missed_while_unplugged_are_counted_from_the_frame_clock():
    """The glove's frames carry no counter: what an unplug cost is estimated from the frame
    clock (last stamp before, first fitted stamp after, over the old link's period) and must
    match the frame indices the virtual glove stamped into its frames."""
    vg = VirtualGlove(rate_hz=100.0, baudrate=0)
    vg.start()
    dev = GloveDevice(vg.path, reconnect=True, reconnect_interval_s=0.05,
                      port_lister=vg.usb_ports("VG000777", "CP2102")).start()
    got = []
    try:
        while len(got) < 300:      # 3 s: the period is known well, as after any real minute
            got.append(int(read_stamp(dev.read(timeout=5.0).raw)))
        vg.unplug()
        assert _wait(lambda: dev.state is DeviceState.RECONNECTING, 5.0)
        time.sleep(0.4)
        vg.replug(new_path=True)
        assert _wait(lambda: dev.counters.frames_disconnected > 0, 10.0)
        got.extend(int(read_stamp(f.raw)) for f in dev.read_available())
    finally:
        dev.close()
        vg.stop()
    jumps = [b - a - 1 for a, b in zip(got, got[1:]) if b - a != 1]
    assert len(jumps) == 1 and jumps[0] > 30           # ~0.45 s at 100 Hz went missing, once
    # an estimate: exact on an idle host, a few frames off at 100 Hz on a loaded one
    assert abs(dev.counters.frames_disconnected - jumps[0]) <= max(6, 0.15 * jumps[0])
    assert any("missed while disconnected" in d for _, k, d in dev.events)


def test_a_stall_is_not_counted_as_frames_missed():
    with VirtualGlove(rate_hz=100.0, baudrate=0) as vg:
        dev = GloveDevice(vg.path, stall_timeout_s=0.2, stall_reconnect_s=0.3, reconnect=True,
                          reconnect_interval_s=0.05).start()
        try:
            assert dev.read(timeout=5.0) is not None
            vg.stall(1.5)
            assert _wait(lambda: dev.counters.reconnects >= 1, 8.0)
            assert dev.read(timeout=8.0) is not None
            time.sleep(0.3)
        finally:
            dev.close()
    assert dev.counters.frames_disconnected == 0
