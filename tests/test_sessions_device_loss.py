"""A device lost mid-recording: the other stream keeps recording, the loss is recorded, the
lost device is retried and recorded again after it comes back."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.device import DeviceLost, DeviceNotFound
from drivers.sources import open_glove
from drivers.glove_patterns import read_stamp
from drivers.replay import SyntheticCamera
from drivers.virtual_glove import VirtualGloveConfig
from sessions import Recorder, RecorderConfig, Session

# frame counts over wall-clock windows: run alone, not beside another test
pytestmark = pytest.mark.serial


class FlakyCamera(SyntheticCamera):
    """Synthetic camera whose stream dies after ``die_after`` frames the first time, and whose
    first ``refuse`` re-opens fail (the USB device is still gone)."""

    def __init__(self, die_after=15, refuse=2, **kw):
        super().__init__(**kw)
        self.die_after, self.refuse, self.opens = die_after, refuse, 0
        self.died = False

    def _open(self):
        self.opens += 1
        if self.died and self.refuse > 0:
            self.refuse -= 1
            raise DeviceNotFound("camera not found (unplugged)")
        super()._open()

    def _run(self):
        if self.died:
            return super()._run()
        self.frames = self.die_after
        super()._run()
        self.frames = None
        self.died = True
        raise DeviceLost("camera: USB transfer error")


def test_camera_lost_glove_keeps_recording(tmp_path):
    glove = open_glove("emulated", emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0))
    cam = FlakyCamera(fps=30, width=80, height=50, cycle=2)
    out = tmp_path / "loss.h5"
    rec = Recorder(out, glove, cam, config=RecorderConfig(duration_s=4.0, reconnect_interval_s=0.2))
    rec.start()
    assert rec.wait(30)
    assert rec.error is None
    with Session(out) as s:
        stamps = read_stamp(s.glove.raw())
        assert np.array_equal(stamps, np.arange(len(stamps))), "glove lost frames"
        assert len(s.glove) > 250                         # ~4 s at 100 Hz, uninterrupted
        ev = [(e.kind, e.detail) for e in s.events]
        kinds = [k for k, _ in ev]
        assert "lost" in kinds and "reconnect" in kinds
        assert kinds.index("lost") < kinds.index("reconnect")
        assert sum(1 for k, d in ev if k == "note" and "reconnect attempt" in d) >= 1
        # camera frames before and after the loss
        assert len(s.camera) > 15
        t = s.camera.t_host_ns
        t_lost = next(e.t_ns for e in s.events if e.kind == "lost")
        assert (t < t_lost).sum() == 15 and (t > t_lost).sum() > 0
        # the gap in camera time is visible, the glove has none
        assert np.diff(t).max() > 0.3e9
        assert np.diff(s.glove.t_host_ns).max() < 0.2e9
    assert cam.opens >= 4      # first open, two refused, one successful
    from sessions import validate
    rep = validate(out)
    assert rep.sound, rep.problems


def test_nonblocking_start_and_failure(tmp_path):
    """GUI use: start(block=False) returns at once; a device that cannot open shows as a failed
    status with a one-line error, and no file is left behind."""
    from drivers.glove import GloveDevice

    rec = Recorder(tmp_path / "nb.h5", GloveDevice("/dev/does-not-exist"))
    rec.start(block=False)
    assert rec.wait(10)
    st = rec.status()
    assert st.state == "failed" and "does-not-exist" in st.error and "\n" not in st.error
    assert list(tmp_path.iterdir()) == []
    rec2 = Recorder(tmp_path / "ok.h5", camera=SyntheticCamera(fps=30, width=40, height=30, cycle=2))
    rec2.start(block=False)
    rec2.marker("m1")
    deadline = 0
    while rec2.status().streams["camera"].frames < 5 and deadline < 100:
        rec2.wait(0.1)
        deadline += 1
    rec2.stop(wait=False)
    assert rec2.wait(20) and rec2.status().state == "stopped"
    with Session(tmp_path / "ok.h5") as s:
        assert len(s.camera) >= 5 and "m1" in [e.detail for e in s.events]


def test_record_oak_driver_unplugged_and_replugged(tmp_path):
    """The real OAK driver over the fake depthai: frames with intrinsics and device times are
    recorded; an unplug mid-recording is a gap in the camera stream with lost/reconnect events
    while the glove records on."""
    import threading

    from drivers.oak import OakCamera, OakConfig
    from helpers.oak_fake import FakeHardware, World, make_fake_dai, unplug_cycle

    hw = FakeHardware()
    cam = OakCamera(config=OakConfig(reconnect=True, reconnect_interval_s=0.05),
                    dai=make_fake_dai(World(hw)))
    glove = open_glove("emulated", emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0))
    stop = threading.Event()
    emitted = []

    th = unplug_cycle(hw, stop, emitted=emitted)   # unplugged from 1.0 s to 1.6 s
    out = tmp_path / "oak.h5"
    rec = Recorder(out, glove, cam, config=RecorderConfig(duration_s=3.0))
    rec.start()
    th.start()
    try:
        assert rec.wait(30)
    finally:
        stop.set()
        th.join(5)
    assert rec.error is None
    with Session(out) as s:
        assert s.camera.kind == "depth" and s.camera.shape == (400, 640)
        assert s.camera.intrinsics is not None and s.camera.intrinsics.width == 640
        assert len(s.camera) > 30
        assert np.all(np.diff(s.camera.seq) > 0)
        assert np.all(s.camera.t_device_ns != s.camera.t_host_ns)   # device clock kept
        kinds = [e.kind for e in s.events]
        assert "lost" in kinds and "reconnect" in kinds
        stamps = read_stamp(s.glove.raw())
        assert np.array_equal(stamps, np.arange(len(stamps)))
        assert np.diff(s.glove.t_host_ns).max() < 0.2e9
        assert s.devices["camera"].get("kind") == "oak"
