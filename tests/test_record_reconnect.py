"""A glove on a real port (a virtual glove on a pty, reached through a fixed path) is unplugged
mid-recording and comes back: recording from the command line and from the desktop app
reconnects it the same way (the device's own reconnect, set by sessions.record), and both
sessions hold the loss, the reconnect and frames after it."""
from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import CAPTURE, REPO
from drivers.virtual_glove import VirtualGlove, VirtualGloveConfig
from sessions import Session
from sessions.format import SessionFormatError


class PluggableGlove:
    """A virtual glove behind a fixed path (a symlink to its pty), as /dev/ttyUSB0 is for a real
    one: ``unplug()`` closes the pty and removes the path, ``plug()`` brings a new one back."""

    def __init__(self, path: Path, rate_hz: float = 100.0) -> None:
        self.path = path
        self.rate_hz = rate_hz
        self.vg: VirtualGlove | None = None
        self.plug()

    def plug(self) -> None:
        self.vg = VirtualGlove(VirtualGloveConfig(rate_hz=self.rate_hz, baudrate=0))
        os.symlink(self.vg.start(), self.path)

    def unplug(self) -> None:
        self.vg.stop()
        self.path.unlink()

    def close(self) -> None:
        if self.vg is not None:
            self.vg.stop()
        if self.path.is_symlink():
            self.path.unlink()


@pytest.fixture
def glove_port(tmp_path):
    g = PluggableGlove(tmp_path / "ttyGLOVE")
    yield g
    g.close()


def _glove_frames(path: Path) -> int:
    try:
        with Session(path) as s:
            return 0 if s.glove is None else len(s.glove)
    except (SessionFormatError, OSError):
        return 0            # being created


def _assert_reconnected(path: Path, port: Path) -> dict:
    """The session holds a loss and a reconnect of the glove on ``port``, and frames after it."""
    with Session(path) as s:
        assert s.state == "closed"
        ev = [(e.t_ns, e.kind, e.detail) for e in s.events]
        lost = [t for t, k, d in ev if k == "lost" and str(port) in d]
        back = [t for t, k, d in ev if k == "reconnect" and str(port) in d]
        assert lost and back, ev
        assert back[0] > lost[0]
        t = s.glove.t_host_ns
        assert (t < lost[0]).sum() > 20 and (t > back[0]).sum() > 20      # before and after
        assert np.all(np.diff(s.glove.seq) > 0)
        # the glove reconnected itself (the device's loop), not the recorder's retry
        assert not [d for _, k, d in ev if k == "reconnect" and "attempt" in d]
        assert s.config["glove"]["reconnect"] is True
        return {"kinds": sorted({k for _, k, _ in ev}), "config": s.config["glove"]}


def test_cli_record_reconnects_a_glove_that_returns(tmp_path, glove_port):
    out = tmp_path / "cli.h5"
    proc = subprocess.Popen(CAPTURE + ["record", "--glove", str(glove_port.path), "--duration", "5",
                                       "--out", str(out), "--quiet"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        partial = Path(str(out) + ".partial")
        deadline = time.monotonic() + 30
        while _glove_frames(partial) < 40 and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.1)
        glove_port.unplug()
        time.sleep(1.0)
        glove_port.plug()
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    _assert_reconnected(out, glove_port.path)



@pytest.mark.gui
def test_gui_record_reconnects_a_glove_that_returns(qtbot, window, tmp_path, glove_port):
    w = window
    w.devices.set_glove_spec(str(glove_port.path))
    w.hub.connect_glove(str(glove_port.path))
    qtbot.waitUntil(lambda: w.hub.glove is not None and w.hub.glove.latest() is not None,
                    timeout=10000)
    glove = w.hub.glove
    assert glove.config.reconnect is True    # the app connects real gloves with reconnect on, as the CLI
    w.recording.name.setText("gui reconnect")
    w.recording.folder.setText(str(tmp_path))
    w.recording.start()
    qtbot.waitUntil(lambda: w.recording.is_recording, timeout=10000)
    qtbot.waitUntil(lambda: w.recording.recorder.status().streams["glove"].frames > 40,
                    timeout=10000)
    glove_port.unplug()
    qtbot.wait(1000)
    glove_port.plug()
    rec = w.recording.recorder
    qtbot.waitUntil(lambda: glove.counters.reconnects == 1, timeout=10000)
    n = rec.status().streams["glove"].frames
    qtbot.waitUntil(lambda: rec.status().streams["glove"].frames > n + 40, timeout=10000)
    w.recording.stop()
    qtbot.waitUntil(lambda: not w.recording.is_recording and not w.recording._busy, timeout=20000)
    assert w.recording.last_path == tmp_path / "gui_reconnect.h5"
    _assert_reconnected(tmp_path / "gui_reconnect.h5", glove_port.path)
    # the device is the app's again, streaming, with its own setting kept
    assert w.hub.glove is glove and glove.config.reconnect is True
    drawn = w.tactile.frames_drawn
    qtbot.waitUntil(lambda: w.tactile.frames_drawn > drawn, timeout=3000)


def test_borrowed_oak_without_reconnect_reconnects_while_recording(tmp_path):
    """The procedure sets a borrowed device's own reconnect for the recording (here the OAK
    driver over the fake depthai, built with reconnect off) and gives the setting back after."""
    import threading

    from drivers.oak import OakCamera, OakConfig
    from helpers.oak_fake import FakeHardware, World, make_fake_dai, unplug_cycle
    from sessions.record import RecordDevices, RecordRequest, Recording

    hw = FakeHardware()
    cam = OakCamera(config=OakConfig(reconnect=False, reconnect_interval_s=0.05),
                    dai=make_fake_dai(World(hw)))
    stop = threading.Event()

    th = unplug_cycle(hw, stop)      # 30 fps while plugged in; unplugged from 1.0 s to 1.6 s
    cam.start()
    th.start()
    try:
        req = RecordRequest(out=tmp_path / "oak.h5", camera="oak", duration_s=3.0)
        rec = Recording(req, RecordDevices.borrowed(camera=cam)).start()
        assert cam.config.reconnect is True
        assert rec.wait(30) and rec.error is None
        assert cam.config.reconnect is False          # the owner's setting again
    finally:
        stop.set()
        th.join(5)
        cam.close()
    with Session(tmp_path / "oak.h5") as s:
        ev = [(e.t_ns, e.kind, e.detail) for e in s.events]
        kinds = [k for _, k, _ in ev]
        assert "lost" in kinds and "reconnect" in kinds, ev
        assert not [d for _, k, d in ev if k == "reconnect" and "attempt" in d]
        t_back = next(t for t, k, _ in ev if k == "reconnect")
        assert (s.camera.t_host_ns > t_back).sum() > 5
        assert s.config["camera"]["reconnect"] is True
