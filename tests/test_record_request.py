"""sessions.record: the record request (checked up front, one line per problem), the recording
procedure the CLI, the demo and the app share (owned and borrowed devices), and the info /
validate reports that `capture info`, `capture validate` and `capture demo` print."""
from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from drivers.device import DeviceState
from drivers.sources import open_glove
from drivers.glove_convert import default_calibration
from drivers.glove_patterns import read_stamp
from drivers.virtual_glove import VirtualGloveConfig
from sessions import Session
from sessions.info import check_session, session_info
from sessions.record import (RecordDevices, RecordRequest, Recording, default_out, open_devices,
                             record_session)


@pytest.mark.parametrize("kw, words", [
    ({}, "nothing to record"),
    ({"glove": "none", "camera": " none "}, "nothing to record"),
    ({"glove": "emulated", "duration_s": 0}, "duration"),
    ({"glove": "emulated", "duration_s": -1}, "duration"),
    ({"glove": "emulated", "glove_rate_hz": 0}, "rate"),
    ({"glove": "emulated", "disk_reserve_bytes": -1}, "reserve"),
    ({"camera": "replay:x", "replay_rate_hz": 0}, "replay rate"),
    ({"glove": "emulated", "glove_baud": 0}, "baud"),
    ({"glove": "emulated", "extrinsics": "ext.json"}, "no camera"),
    ({"glove": "emulated", "out": "x.txt"}, "must end in .h5"),
    ({"glove": "emulated", "metadata": ["s01"]}, "metadata"),
    ({"glove": "emulated", "glove_settings": {"dtr": True}}, "port or URL"),
    ({"glove": "/dev/ttyUSB0", "glove_settings": {"colour": 1}}, "unknown glove settings"),
    ({"glove": "emulated", "camera_settings": {"fps": 15.0}}, "no camera"),
    ({"camera": "synthetic", "camera_settings": {"fps": 15.0}}, "not an OAK"),
])
def test_bad_requests_are_one_line_errors(kw, words):
    with pytest.raises(ValueError) as e:
        RecordRequest(**kw)
    msg = str(e.value)
    assert words in msg and "\n" not in msg


def test_request_defaults():
    req = RecordRequest(glove="emulated", camera="none")
    assert req.camera is None and req.glove == "emulated"
    assert req.out.parent == Path("recordings") and req.out.name.endswith("Z.h5")
    assert default_out("x", prefix="demo-").name.startswith("demo-")
    cfg = RecordRequest(glove="emulated", duration_s=2.0, disk_reserve_bytes=5).recorder_config()
    assert cfg.duration_s == 2.0 and cfg.disk_reserve_bytes == 5


def test_record_session_owned_devices(tmp_path):
    calib = default_calibration()
    calib.tare = np.full((24, 48), 7.0)
    cpath = tmp_path / "calib.json"
    calib.save(cpath)
    out = tmp_path / "s.h5"
    req = RecordRequest(out=out, glove="emulated", camera="synthetic:30", duration_s=1.5,
                        metadata={"subject": "s02", "object": "cup", "custom": {"k": 1}},
                        calibration=cpath, glove_rate_hz=100.0)
    started, statuses = [], []
    res = record_session(req, on_start=started.append, on_status=statuses.append)
    assert res.ok and res.path == out and out.exists() and res.frames > 0
    assert len(started) == 1 and isinstance(started[0], Recording)
    # polled while recording; the last poll may land just after the recorder finished
    assert statuses and statuses[0].state == "recording"
    assert {st.state for st in statuses} <= {"recording", "stopping", "stopped"}
    assert res.status.state == "stopped"
    with Session(out) as s:
        assert s.metadata == {"subject": "s02", "object": "cup", "custom": {"k": 1}}
        assert np.array_equal(read_stamp(s.glove.raw()), np.arange(len(s.glove)))
        assert len(s.glove) > 100 and len(s.camera) > 30
        assert np.allclose(s.glove.calibration.tare, 7.0)
        # the emulator's settings and the glove's are stored, as from `capture record`
        assert s.config["glove_emulator"]["rate_hz"] == 100.0
        assert s.config["glove"]["port"] == "emulated" and s.config["glove"]["reconnect"] is False
    # the recording owned the devices: closed at the end
    assert started[0].devices.owned
    assert all(d.state is DeviceState.CLOSED for d in (started[0].devices.glove,
                                                       started[0].devices.camera))


def test_stop_event_ends_the_recording(tmp_path):
    stop = threading.Event()
    seen = []

    def on_status(st):
        seen.append(st.streams["glove"].frames)
        if st.streams["glove"].frames >= 20:
            stop.set()

    res = record_session(RecordRequest(out=tmp_path / "e.h5", glove="emulated",
                                       glove_rate_hz=100.0), on_status=on_status, stop_event=stop)
    assert res.ok and 20 <= res.status.streams["glove"].frames < 400
    with Session(res.path) as s:
        assert s.state == "closed" and s.events[-1].kind == "stop"


def test_start_errors_close_owned_devices(tmp_path):
    existing = tmp_path / "there.h5"
    existing.write_bytes(b"x")
    rec = Recording(RecordRequest(out=existing, glove="emulated"))
    with pytest.raises(FileExistsError, match="already exists"):
        rec.start()
    assert rec.devices.glove.state is DeviceState.CLOSED
    assert existing.read_bytes() == b"x"
    with pytest.raises(Exception) as e:
        Recording(RecordRequest(out=tmp_path / "c.h5", glove="emulated",
                                calibration=tmp_path / "missing.json"))
    assert "missing.json" in str(e.value)
    bad_ext = tmp_path / "ext.json"
    bad_ext.write_text("{}")
    with pytest.raises(ValueError) as e:
        Recording(RecordRequest(out=tmp_path / "d.h5", camera="synthetic",
                                extrinsics=bad_ext))
    assert "ext.json" in str(e.value) and "\n" not in str(e.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ext.json", "there.h5"]


def test_borrowed_devices_keep_streaming(tmp_path):
    glove = open_glove("emulated", emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0))
    glove.start()
    try:
        assert glove.read(timeout=5) is not None
        req = RecordRequest(out=tmp_path / "b.h5", glove="emulated", duration_s=1.0)
        with pytest.raises(ValueError, match="does not match"):
            Recording(req, RecordDevices.borrowed(camera=glove))
        rec = Recording(req, RecordDevices.borrowed(glove)).start()
        assert rec.wait(20) and rec.error is None
        assert glove.state is DeviceState.STREAMING        # the caller's: still running
        assert glove.read(timeout=5) is not None
        with Session(rec.result_path) as s:
            assert len(s.glove) > 50
            assert s.config["glove_emulator"]["rate_hz"] == 100     # as when the procedure owns it
    finally:
        glove.close()


def test_open_devices_builds_what_the_request_names(tmp_path):
    devs = open_devices(RecordRequest(glove="/dev/ttyUSB9", camera="synthetic:15"))
    try:
        assert devs.owned and devs.glove.config.reconnect is True     # a real port reconnects
        assert devs.camera.describe()["fps"] == 15.0 and devs.camera.state is DeviceState.CLOSED
        assert set(devs.configs) == {"glove"}
    finally:
        devs.close()
    devs = open_devices(RecordRequest(glove="/dev/ttyUSB9", reconnect=False))
    assert devs.glove.config.reconnect is False and devs.camera is None
    with pytest.raises(ValueError, match="bogus"):
        open_devices(RecordRequest(camera="bogus"))


def test_info_and_check_reports(tmp_path):
    out = tmp_path / "r.h5"
    res = record_session(RecordRequest(out=out, glove="emulated", duration_s=0.6,
                                       glove_rate_hz=100.0))
    assert res.ok
    d = session_info(out, events=True)
    assert d["streams"]["glove"]["frames"] == res.status.streams["glove"].frames
    kinds = [e["kind"] for e in d["event_log"]]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    assert "event_log" not in session_info(out)
    chk = check_session(out)
    assert chk.report.sound and chk.repaired is None
    with pytest.raises(ValueError, match="repair"):
        check_session(out, out=tmp_path / "x.h5")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not a session")
    assert not check_session(junk).report.sound


def test_link_and_camera_settings_reach_the_devices(tmp_path):
    """What `capture record --reset-board --glove-stall-timeout 3 --oak-fps 15` asks for is in
    the configs of the devices the recording opens (and so in the session)."""
    req = RecordRequest(out=tmp_path / "s.h5", glove="/dev/ttyUSB9", camera="oak:ABC",
                        glove_settings={"dtr": True, "rts": True, "stall_timeout_s": 3.0},
                        camera_settings={"fps": 15.0})
    devs = open_devices(req)
    try:
        g = devs.glove.config
        assert (g.dtr, g.rts, g.stall_timeout_s, g.exclusive) == (True, True, 3.0, True)
        assert devs.camera.config.fps == 15.0
    finally:
        devs.close()

