"""Calibration tab (time-offset estimate from a session) and the replay camera in the app,
on real session files (Qt offscreen)."""
from __future__ import annotations

import numpy as np
import pytest

import PySide6  # noqa: E402,F401  (a declared dependency: a broken install must fail, not skip)
import pytestqt  # noqa: E402,F401

from PySide6 import QtCore  # noqa: E402

pytestmark = pytest.mark.gui


from helpers import tap_session as _tap  # noqa: E402


def write_tap_session(path, offset_s, T=8.0, taps=3, seed=0):
    """A shorter, lighter tap session than the CLI tests' (GUI tests share one event loop)."""
    return _tap.write_tap_session(path, offset_s, T=T, taps=taps, seed=seed, end_margin=2.0,
                                  jitter=0.2, tap_s=(0.25, 0.45), table_points=2000,
                                  finger_points=200, zero_unconnected=False)


def test_time_offset_estimate_from_a_session(qtbot, window, tmp_path):
    # The estimate imports Open3D (table-plane fit). Under pytest that first import is slowed
    # down badly by assertion rewriting of Open3D's dash/plotly imports when it happens in a
    # worker thread; import it here, in the main thread, as the app's users never notice.
    import open3d  # noqa: F401
    from sessions.reader import Session

    w = window
    path = write_tap_session(tmp_path / "taps.h5", offset_s=0.15)
    w.tabs.setCurrentWidget(w.calib_tab)
    w.calib_tab.sync_path.setText(str(path))
    w.calib_tab.sync_write.setChecked(True)
    qtbot.mouseClick(w.calib_tab.sync_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w.calib_tab.sync_result is not None or bool(w.messages), timeout=30000)
    assert not w.messages, w.messages and w.messages[-1].text()
    res = w.calib_tab.sync_result
    assert abs(res.offset_s - 0.15) < 0.025
    assert "offset +1" in w.calib_tab.sync_label.text() and "written" in w.calib_tab.sync_label.text()
    with Session(path) as s:
        assert abs(s.time_offset_ns - 150_000_000) < 25_000_000


def test_time_offset_from_a_glove_only_session_is_a_message(qtbot, window, tmp_path):
    from sessions.writer import SessionWriter

    path = tmp_path / "glove_only.h5"
    wr = SessionWriter(path)
    wr.append_glove(np.zeros((5, 24, 48), np.uint16), np.arange(5) * 25_000_000, np.arange(5))
    wr.close()
    w = window
    w.calib_tab.estimate_offset(str(path))
    qtbot.waitUntil(lambda: bool(w.messages), timeout=10000)
    assert "camera" in w.messages[-1].text()
    assert w.calib_tab.sync_button.isEnabled()


def test_replay_camera_feeds_the_cloud_view(qtbot, window, tmp_path):
    w = window
    path = write_tap_session(tmp_path / "replay.h5", offset_s=0.0, T=2.0, taps=1)
    w.devices.set_camera_spec(f"replay:{path}")
    qtbot.mouseClick(w.devices.camera_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w.cloud.frames_drawn >= 3, timeout=10000)
    assert w.devices.camera_lamp.state in ("streaming", "finished")
    assert w.cloud.n_points > 1000
    qtbot.mouseClick(w.devices.camera_button, QtCore.Qt.MouseButton.LeftButton)   # disconnect
    qtbot.waitUntil(lambda: w.hub.camera is None, timeout=5000)


def test_live_tare_keeps_the_base_and_enables_drift(qtbot, window, tmp_path):
    """The connected glove, the calibration in use as the base, the drift option: the same job
    the CLI builds (calib.tare_job.TareJob)."""
    from drivers.glove_convert import default_calibration

    w = window
    base = default_calibration()
    base.meta = {"lab": "bench 2"}
    p = tmp_path / "base.json"
    base.save(p)
    assert w.calib_tab.load_calibration(str(p))
    w.devices.set_glove_spec("emulated")
    qtbot.mouseClick(w.devices.glove_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w.hub.glove is not None and w.hub.glove.latest() is not None,
                    timeout=10000)
    w.calib_tab.tare_seconds.setValue(0.5)
    w.calib_tab.tare_drift.setChecked(True)
    assert w.calib_tab.start_tare() is not None
    qtbot.waitUntil(lambda: w.calib_tab.tare_result is not None or bool(w.messages), timeout=10000)
    assert not w.messages, w.messages and w.messages[-1].text()
    cal = w.calibration
    assert cal.drift["enabled"] is True and cal.meta["lab"] == "bench 2"
    assert cal.source == "capture calibrate tare --glove emulated"
    assert 10 <= cal.meta["tare"]["frames"] <= 30          # 0.5 s of a 40 Hz glove


def test_tare_from_a_missing_recording_is_a_message(qtbot, window, tmp_path):
    w = window
    w.calib_tab.tare_recording.setText(str(tmp_path / "nothing.h5"))
    assert w.calib_tab.start_tare() is None
    assert "no such file" in w.messages[-1].text()
    assert w.calib_tab.tare_button.isEnabled()
