"""The desktop app with real widgets on Qt's offscreen platform (pytest-qt): the virtual glove
over a pty, the real recorder and session reader, real session files.

The 3-D view runs in its 2-D fallback here (the offscreen platform has no OpenGL); the OpenGL
path is tested under Xvfb in test_gui_screenshot.py.
"""
from __future__ import annotations

import numpy as np
import pytest

import PySide6  # noqa: E402,F401  (a declared dependency: a broken install must fail, not skip)
import pytestqt  # noqa: E402,F401

from PySide6 import QtCore, QtWidgets  # noqa: E402

pytestmark = pytest.mark.gui


def _connect_virtual_glove(qtbot, w):
    w.devices.set_glove_spec("emulated")
    qtbot.mouseClick(w.devices.glove_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w.hub.glove is not None and w.hub.glove.latest() is not None, timeout=10000)
    qtbot.waitUntil(lambda: w.tactile.frames_drawn > 0, timeout=5000)


def test_record_3s_from_virtual_glove(qtbot, window, tmp_path):
    from drivers.glove_patterns import read_stamp
    from sessions.reader import Session

    w = window
    _connect_virtual_glove(qtbot, w)
    assert w.devices.glove_lamp.state == "streaming"
    w.recording.name.setText("gui test 1")
    w.recording.subject.setText("s01")
    w.recording.object_.setText("bottle")
    w.recording.task.setText("grasp")
    w.recording.folder.setText(str(tmp_path))
    w.activateWindow()
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Space)          # space = record
    qtbot.waitUntil(lambda: w.recording.is_recording, timeout=10000)
    assert not w.devices.glove_button.isEnabled()          # devices locked while recording
    qtbot.wait(1000)
    w.recording.marker_text.setText("grasp starts")
    qtbot.mouseClick(w.recording.marker_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.wait(2000)
    qtbot.waitUntil(lambda: "REC" in w.sb_record.text(), timeout=3000)
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Space)          # space = stop
    qtbot.waitUntil(lambda: not w.recording.is_recording and not w.recording._busy, timeout=20000)

    path = tmp_path / "gui_test_1.h5"
    assert w.recording.last_path == path
    assert path.exists() and not (tmp_path / "gui_test_1.h5.partial").exists()
    with Session(path) as s:
        assert s.state == "closed"
        assert s.metadata["subject"] == "s01" and s.metadata["object"] == "bottle"
        assert s.metadata["task"] == "grasp"
        n = len(s.glove)
        assert n > 40                                      # ~3 s at 40 Hz
        seq = s.glove.seq
        assert np.array_equal(np.diff(seq), np.ones(n - 1))  # no frame lost
        stamps = np.array([read_stamp(s.glove.raw(i)) for i in (0, n // 2, n - 1)])
        assert stamps[1] - stamps[0] == n // 2 and stamps[2] - stamps[0] == n - 1
        assert "grasp starts" in s.summary()["markers"]
        assert s.summary()["streams"]["glove"]["dropped"] == 0
    # the glove keeps streaming to the views after the recording
    drawn = w.tactile.frames_drawn
    qtbot.waitUntil(lambda: w.tactile.frames_drawn > drawn, timeout=3000)
    assert w.hub.glove is not None and w.devices.glove_button.isEnabled()
    # the browser lists it
    w.browser.folder.setText(str(tmp_path))
    w.tabs.setCurrentWidget(w.browser)
    qtbot.waitUntil(lambda: w.browser.table.topLevelItemCount() == 1, timeout=5000)
    assert w.browser.table.topLevelItem(0).text(0) == "gui_test_1.h5"
    assert w.browser.table.topLevelItem(0).text(5) == "s01"


def _write_session(path, n_glove=50, n_cam=12):
    """A small session with known frames: glove frame i has raw value 100 + 10 i everywhere
    (i < 350), the depth image of camera frame j is 400 + 20 j mm."""
    from drivers.synthetic_depth import default_intrinsics
    from sessions.writer import SessionWriter

    intr = default_intrinsics(64, 40)
    t0 = 1_000_000_000_000
    gt = t0 + np.arange(n_glove, dtype=np.int64) * 25_000_000          # 40 Hz
    ct = t0 + 5_000_000 + np.arange(n_cam, dtype=np.int64) * 100_000_000  # 10 fps
    raw = (100 + 10 * np.arange(n_glove))[:, None, None] * np.ones((1, 24, 48))
    depth = (400 + 20 * np.arange(n_cam))[:, None, None] * np.ones((1, 40, 64))
    w = SessionWriter(path, camera_kind="depth", depth_shape=(40, 64), intrinsics=intr.to_dict())
    w.append_glove(raw.astype(np.uint16), gt, np.arange(n_glove))
    w.append_depth(depth.astype(np.uint16), ct, ct, np.arange(n_cam))
    w.close()
    return gt, ct


def test_playback_scrub_shows_frame_at_slider(qtbot, window, tmp_path):
    w = window
    path = tmp_path / "known.h5"
    gt, ct = _write_session(path)
    w.browser.folder.setText(str(tmp_path))
    w.tabs.setCurrentWidget(w.browser)
    qtbot.waitUntil(lambda: w.browser.table.topLevelItemCount() == 1, timeout=5000)
    w.browser.table.setCurrentItem(w.browser.table.topLevelItem(0))
    qtbot.mouseClick(w.browser.open_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w.source is not w.live_source, timeout=5000)
    assert w.tabs.currentIndex() == 0 and w.playback.isVisible()
    t0 = min(gt[0], ct[0])
    slider = w.playback.slider
    assert slider.maximum() == round((max(gt[-1], ct[-1]) - t0) / 1e6)
    for pos_ms in (0, 333, 612, 1000, slider.maximum()):
        slider.setValue(pos_ms)                         # as a drag would
        qtbot.wait(10)
        t = t0 + pos_ms * 1_000_000
        gi = max(int(np.searchsorted(gt, t, side="right")) - 1, 0)
        ci = max(int(np.searchsorted(ct, t, side="right")) - 1, 0)
        raw = w.tactile._last_raw
        assert int(raw[0, 0]) == 100 + 10 * gi, pos_ms
        assert w.cloud._last_key[-1] == ci
        assert f"glove #{gi}" in w.playback.frame_label.text()
    # play at 4x: the position moves on its own, the views follow
    w.playback.seek(0.0)
    w.playback.speed_box.setCurrentIndex(w.playback.speed_box.findData(4.0))
    w.playback.play_button.setChecked(True)
    qtbot.waitUntil(lambda: w.playback.source.position_s > 0.3, timeout=3000)
    qtbot.waitUntil(lambda: int(w.tactile._last_raw[0, 0]) > 100, timeout=3000)
    w.playback.play_button.setChecked(False)
    qtbot.mouseClick(w.playback.live_button, QtCore.Qt.MouseButton.LeftButton)
    assert w.source is w.live_source and not w.playback.isVisible()


def test_bad_inputs_show_a_message_and_keep_the_app_alive(qtbot, window, tmp_path):
    w = window
    # no port
    w.devices.glove_box.setEditText("")
    qtbot.mouseClick(w.devices.glove_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(w.messages) == 1, timeout=3000)
    assert "No glove port" in w.messages[-1].text()
    # a port that does not exist
    w.devices.glove_box.setEditText(str(tmp_path / "no-such-tty"))
    qtbot.mouseClick(w.devices.glove_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(w.messages) == 2, timeout=5000)
    assert "no-such-tty" in w.messages[-1].text()
    assert w.hub.glove is None and w.devices.glove_lamp.state == "disconnected"
    # a camera that does not exist
    w.devices.set_camera_spec(f"replay:{tmp_path / 'missing.h5'}")
    qtbot.mouseClick(w.devices.camera_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: len(w.messages) == 3, timeout=5000)
    assert "missing.h5" in w.messages[-1].text()
    # an unreadable session: listed as such, and opening it shows a message
    bad = tmp_path / "broken.h5"
    bad.write_bytes(b"this is not an HDF5 file at all")
    w.browser.folder.setText(str(tmp_path))
    w.browser.refresh()
    qtbot.waitUntil(lambda: w.browser.table.topLevelItemCount() == 1, timeout=5000)
    assert w.browser.table.topLevelItem(0).text(1) == "unreadable"
    w.open_session(str(bad))
    qtbot.waitUntil(lambda: len(w.messages) == 4, timeout=5000)
    assert "broken.h5" in w.messages[-1].text()
    assert w.source is w.live_source
    # recording with nothing connected
    w.recording.toggle()
    qtbot.waitUntil(lambda: len(w.messages) == 5, timeout=3000)
    assert "Nothing to record" in w.messages[-1].text()
    # a calibration file that is not one
    junk = tmp_path / "calib.json"
    junk.write_text("{not json")
    assert not w.calib_tab.load_calibration(str(junk))
    assert len(w.messages) == 6 and "calib.json" in w.messages[-1].text()
    # the app still works: the virtual glove connects and draws
    for box in w.messages:
        assert isinstance(box, QtWidgets.QMessageBox) and not box.isModal()
    _connect_virtual_glove(qtbot, w)


def test_tare_with_progress_updates_the_calibration(qtbot, window):
    w = window
    _connect_virtual_glove(qtbot, w)
    seen = []
    w.calib_tab.tare_progress.valueChanged.connect(seen.append)
    w.calib_tab.tare_seconds.setValue(1.0)
    task = w.calib_tab.start_tare()
    assert task is not None
    qtbot.waitUntil(lambda: w.calib_tab.tare_result is not None, timeout=10000)
    assert w.calibration.tare is not None
    assert w.tactile.calib is w.calibration                # the views draw with the new calibration
    assert seen and seen[-1] == 100 and len(set(seen)) > 2  # progress went up in steps
    assert "taxels masked" in w.calib_tab.mask_summary.text()


def test_tare_without_glove_is_a_message(qtbot, window):
    w = window
    assert w.calib_tab.start_tare() is None
    assert "Connect the glove" in w.messages[-1].text()


def test_loaded_calibration_mask_is_drawn(qtbot, window, tmp_path):
    from drivers.glove_convert import default_calibration
    from drivers.glove_layout import default_layout
    from capture.gui.tactile_view import MASKED_RGBA, NO_TAXEL_RGBA

    lay = default_layout()
    calib = default_calibration()
    mask = np.zeros((24, 48), bool)
    r, c = lay.cells[7]
    mask[r, c] = True
    calib.mask = mask
    p = tmp_path / "masked.json"
    calib.save(p)
    w = window
    assert w.calib_tab.load_calibration(str(p))
    assert w.calibration.mask[r, c]
    raw = np.full((24, 48), 3000, np.uint16)
    w.tactile.show_frame(raw, key="k1")
    img = w.tactile.image.image
    assert tuple(img[r, c]) == MASKED_RGBA
    r2, c2 = np.argwhere(~lay.connected)[0]
    assert tuple(img[r2, c2]) == NO_TAXEL_RGBA
    live = lay.cells[8]
    assert tuple(img[live[0], live[1]]) not in (MASKED_RGBA, NO_TAXEL_RGBA)
    assert len(w.tactile.masked_cells.data) == 1             # the red cross on the heatmap
    assert len(w.tactile.hand.masked_scatter.data) == 1      # ... and on the hand


def test_recording_panel_shows_losses_per_cause_and_a_failed_stream(window):
    """What the recorder knows is wrong with a stream is on screen, not only in the file."""
    from sessions.record_types import RecorderStatus, StreamStatus

    glove = StreamStatus(frames=100, received=103, rate_hz=40.0, dropped=3, state="streaming",
                         lost={"lost_on_wire": 2, "queue_overflow": 1, "sequence_gap": 0})
    cam = StreamStatus(frames=0, received=30, state="failed", not_recorded=30,
                       note="camera: no first frame within 10 s <oak>")
    st = RecorderStatus(state="recording", path="s.h5.partial", final_path="s.h5",
                        elapsed_s=2.5, file_bytes=1_000_000,
                        streams={"glove": glove, "camera": cam}, skew_ms=None,
                        max_skew_ms=None, events=3, error=None)
    window.recording._show_status(st)
    text = window.recording.details.text()
    assert "2 lost on wire" in text and "1 queue overflow" in text and "sequence gap" not in text
    assert "[failed]" in text and "30 frames received but not recorded" in text
    assert "&lt;oak&gt;" in text                       # device text is escaped, never markup
