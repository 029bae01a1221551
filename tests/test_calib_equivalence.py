"""One procedure, two front ends: the same input through `capture calibrate` (a real subprocess)
and through the GUI's calibration tab (the real widget, offscreen) gives the same file.

Tare: a recorded rest session with a region whose taxels all read 0 - dead only by the base
calibration's rest levels (the GUI once ignored them) - and drift tracking on (the GUI once
had no such option). Time sync: a tap session, the time-offset file and the offset stored in
the session. ``SOURCE_DATE_EPOCH`` pins the files' ``created`` stamp, so nothing is excluded
from the comparison.
"""
from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

import PySide6  # noqa: F401  (a declared dependency: a broken install must fail, not skip)
import pytestqt  # noqa: F401
from PySide6 import QtCore

from drivers.glove_convert import GloveCalibration, default_calibration
from drivers.glove_layout import default_layout
from helpers import run_capture
from helpers.rest_session import write_rest_session
from helpers.tap_session import write_tap_session

pytestmark = pytest.mark.gui

EPOCH = "1765800000"
DEAD_REGION = "index_finger3"


def _cli(*args):
    env = dict(os.environ, SOURCE_DATE_EPOCH=EPOCH)
    proc = run_capture("calibrate", *args, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc


def _click(qtbot, button):
    qtbot.mouseClick(button, QtCore.Qt.MouseButton.LeftButton)


def test_tare_cli_and_gui_write_the_same_calibration(qtbot, window, tmp_path):
    session = write_rest_session(tmp_path / "rest.h5", seconds=4.0, dead_region=DEAD_REGION)
    base = tmp_path / "base.json"
    cal = default_calibration()
    cal.source, cal.meta = "the lab's table", {"lab": "bench 2"}
    cal.save(base)

    cli_out = tmp_path / "cli.json"
    _cli("tare", "--from", session, "--start", "0.5", "--seconds", "2", "--calib", base,
         "--drift", "--out", cli_out)

    w = window
    tab = w.calib_tab
    assert tab.load_calibration(str(base))
    tab.tare_recording.setText(str(session))
    tab.tare_start.setValue(0.5)
    tab.tare_seconds.setValue(2.0)
    tab.tare_drift.setChecked(True)
    _click(qtbot, tab.tare_button)
    qtbot.waitUntil(lambda: tab.tare_result is not None or bool(w.messages), timeout=20000)
    assert not w.messages, w.messages and w.messages[-1].text()
    gui_out = tmp_path / "gui.json"
    assert tab.save_calibration(str(gui_out))

    cli_doc, gui_doc = json.loads(cli_out.read_text()), json.loads(gui_out.read_text())
    assert cli_doc == gui_doc
    # ... and it is the right calibration: the base's rest levels judged the region dead, the
    # drift option is on, the base's curves and meta are kept, 80 frames (2 s at 40 Hz) used.
    got = GloveCalibration.load(cli_out)
    lay = default_layout()
    cells = lay.cells[lay.region_taxels(DEAD_REGION)]
    assert got.mask[cells[:, 0], cells[:, 1]].all()
    assert int(got.mask[lay.connected].sum()) == len(cells)
    assert {why for _, _, why in got.meta["tare"]["masked"]} == {"dead"}
    assert got.meta["tare"]["frames"] == 80 and got.meta["lab"] == "bench 2"
    assert got.drift["enabled"] is True
    assert got.source == f"capture calibrate tare --from {session}"
    assert w.calibration.tare is not None and w.calibration.drift["enabled"] is True
    assert "drift tracking on" in tab.tare_label.text()


def test_time_sync_cli_and_gui_write_the_same_offset(qtbot, window, tmp_path, monkeypatch):
    import open3d  # noqa: F401  (imported in the main thread: see test_gui_calibration.py)

    from sessions.reader import Session

    monkeypatch.setenv("SOURCE_DATE_EPOCH", EPOCH)
    a = write_tap_session(tmp_path / "a.h5", 0.12, T=8.0, taps=3, end_margin=2.0, jitter=0.2,
                          tap_s=(0.25, 0.45), table_points=2000, finger_points=200)
    b = tmp_path / "b.h5"
    shutil.copyfile(a, b)
    cli_out, gui_out = tmp_path / "cli.json", tmp_path / "gui.json"
    _cli("sync", a, "--write", "--out", cli_out)

    w = window
    tab = w.calib_tab
    tab.sync_path.setText(str(b))
    tab.sync_write.setChecked(True)
    tab.sync_out.setText(str(gui_out))
    _click(qtbot, tab.sync_button)
    qtbot.waitUntil(lambda: tab.sync_result is not None or bool(w.messages), timeout=60000)
    assert not w.messages, w.messages and w.messages[-1].text()

    cli_doc, gui_doc = json.loads(cli_out.read_text()), json.loads(gui_out.read_text())
    assert cli_doc.pop("source") == str(a) and gui_doc.pop("source") == str(b)  # the input's name
    assert cli_doc == gui_doc
    assert cli_doc["created"] == "2025-12-15T12:00:00+00:00"
    assert abs(cli_doc["offset_ns"] - 120_000_000) < 25_000_000
    with Session(a) as sa, Session(b) as sb:
        assert sa.time_offset_ns == sb.time_offset_ns == cli_doc["offset_ns"]
        assert sa.drift_ppm == sb.drift_ppm == cli_doc["drift_ppm"]
        assert sa.attrs.get("time_offset_source") == sb.attrs.get("time_offset_source")
    assert "saved in gui.json" in tab.sync_label.text()


def test_tare_from_a_frames_file_matches_the_live_recording(tmp_path):
    """--save-frames keeps the rest frames; a tare from that file gives the same calibration as
    the live tare that recorded them (up to the recorded source)."""
    live, frames = tmp_path / "live.json", tmp_path / "rest.npz"
    _cli("tare", "--glove", "emulated", "--seconds", "0.5", "--save-frames", frames, "--out", live)
    again = tmp_path / "again.json"
    proc = _cli("tare", "--from", frames, "--out", again)
    assert "0 taxels masked" in proc.stdout
    d1, d2 = json.loads(live.read_text()), json.loads(again.read_text())
    assert d1.pop("source") == "capture calibrate tare --glove emulated"
    assert d2.pop("source") == f"capture calibrate tare --from {frames}"
    assert d1 == d2
    with np.load(frames) as z:
        assert z["raw"].shape[1:] == (24, 48) and d1["meta"]["tare"]["frames"] == len(z["raw"])


def test_extrinsics_cli_and_gui_write_the_same_file(qtbot, window, tmp_path, monkeypatch):
    """A table-plane fit of a saved cloud, written as a file and stored in a session."""
    import open3d  # noqa: F401  (imported in the main thread: see test_gui_calibration.py)

    from calib.extrinsics import plane_error
    from sessions.reader import Session

    monkeypatch.setenv("SOURCE_DATE_EPOCH", EPOCH)
    rng = np.random.default_rng(1)
    # a table 0.7 m below the camera, tilted 20 deg about x (camera frame: y down, z forward)
    a = np.radians(20)
    n = np.array([0.0, -np.cos(a), -np.sin(a)])          # towards the camera
    u, v = np.cross(n, [1.0, 0, 0]), np.array([1.0, 0, 0])
    table = 0.7 * -n + rng.uniform(-0.4, 0.4, (4000, 1)) * u + rng.uniform(-0.4, 0.4, (4000, 1)) * v
    clutter = rng.uniform(-0.3, 0.3, (500, 3)) + [0, 0, 0.5]
    pts = tmp_path / "cloud.npy"
    np.save(pts, np.concatenate([table + rng.normal(0, 0.001, table.shape), clutter]))
    sa = write_tap_session(tmp_path / "a.h5", 0.0, T=1.0, taps=1, end_margin=0.2,
                           table_points=500, finger_points=50)
    sb = tmp_path / "b.h5"
    shutil.copyfile(sa, sb)
    cli_out, gui_out = tmp_path / "cli.json", tmp_path / "gui.json"
    _cli("extrinsics", "--points", pts, "--method", "plane", "--out", cli_out, "--write", sa)

    w = window
    tab = w.calib_tab
    tab.ext_input.setText(str(pts))
    tab.ext_method.setCurrentText("plane")
    tab.ext_out.setText(str(gui_out))
    tab.ext_write.setText(str(sb))
    _click(qtbot, tab.ext_button)
    qtbot.waitUntil(lambda: tab.extrinsics_result is not None or bool(w.messages), timeout=30000)
    assert not w.messages, w.messages and w.messages[-1].text()

    cli_doc, gui_doc = json.loads(cli_out.read_text()), json.loads(gui_out.read_text())
    assert cli_doc == gui_doc
    assert cli_doc["method"] == "table-plane" and cli_doc["source"] == str(pts)
    dh, dang = plane_error(np.array(cli_doc["T_world_camera"]), n, 0.7)
    assert dh < 0.002 and dang < 0.5
    with Session(sa) as s1, Session(sb) as s2:
        np.testing.assert_array_equal(s1.extrinsics.T_world_camera, s2.extrinsics.T_world_camera)
        np.testing.assert_array_equal(s1.extrinsics.T_world_camera, cli_doc["T_world_camera"])
    assert "saved in gui.json" in tab.ext_label.text() and "stored in b.h5" in tab.ext_label.text()
