"""Regression tests of the desktop app's lifecycle, playback stepping and session browser
(real widgets offscreen, real subprocesses where the bug involves them)."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import PySide6  # noqa: F401  (a declared dependency: a broken install must fail, not skip)
from PySide6 import QtCore

ROOT = Path(__file__).resolve().parents[1]


# ---- children of the ProcessJob test (module level: the fork server imports them) ----------
def _chatty_child(queue, stop_event, app_nice=None):
    """Fills the pipe with large messages nobody reads, then waits for stop."""
    for _ in range(8):
        queue.put(("frame", {"points": np.zeros((20000, 3), np.float32)}))
    while not stop_event.is_set():
        time.sleep(0.01)
    queue.put(("stopped", {}))


# ---- 1: quitting while background tasks still run ---------------------------------------------
def test_quit_right_after_the_reconstruction_tab_is_clean(tmp_path):
    """`capture gui --tab reconstruction --screenshot --after 0` quits while the torch warm-up
    runs: exit 0, no traceback (was: segfault, or 'Signal source has been deleted')."""
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    p = subprocess.run([sys.executable, "-m", "capture", "gui", "--tab", "reconstruction",
                        "--screenshot", str(tmp_path / "o.png"), "--after", "0",
                        "--sessions", str(tmp_path)],
                       env=env, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr and "RuntimeError" not in p.stderr, p.stderr


def test_close_waits_for_tasks_and_drops_late_results(qtbot, tmp_path, capfd):
    from capture.gui.app import make_app
    from capture.gui.main_window import MainWindow
    from capture.gui.workers import run_in_background

    make_app()
    w = MainWindow(sessions_dir=tmp_path, use_gl=False)
    w.show()
    got, dropped = [], []
    release = threading.Event()

    def slow(task):
        release.wait(5)
        time.sleep(0.3)
        return "late"

    def boom(task):
        release.wait(5)
        time.sleep(0.3)
        raise KeyboardInterrupt("late failure")   # would print a traceback

    t1 = run_in_background(slow, got.append, got.append, name="slow")
    t1.on_dropped = dropped.append
    t2 = run_in_background(boom, got.append, got.append, name="boom")
    release.set()
    w.close()                                    # waits (bounded) for both threads
    assert t1.finished.is_set() and t2.finished.is_set()
    w.deleteLater()
    QtCore.QCoreApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete.value)
    qtbot.wait(100)
    assert got == [] and dropped == ["late"]     # nothing reached the destroyed window
    err = capfd.readouterr().err
    assert "Traceback" not in err and "late failure" not in err


# ---- 2: closing while a child's unread messages fill the pipe ----------------------------------
def test_process_job_shutdown_drains_the_queue(qtbot):
    from capture.gui.recon_worker import ProcessJob

    job = ProcessJob(_chatty_child, name="chatty").start()
    job.timer.stop()                                  # nobody polls: the pipe fills up
    time.sleep(1.0)
    while job.process.is_alive() and job.queue.empty():
        time.sleep(0.05)                              # the fork server may still be starting
    time.sleep(0.5)
    t0 = time.monotonic()
    job.shutdown(timeout=4.0)
    took = time.monotonic() - t0
    assert job.process.exitcode == 0, job.process.exitcode   # ended by itself, not SIGKILL
    assert took < 2.0, took
    assert not job.running


# ---- 3: frame steps in playback ---------------------------------------------------------------
def _write_session(path, n_glove=12, n_cam=6):
    """Glove frames 25.0003 ms apart (times off the slider's 1 ms grid), camera 100 ms apart;
    glove frame i reads 100 + 10 i, camera frame j 400 + 20 j mm."""
    from drivers.synthetic_depth import default_intrinsics
    from sessions.writer import SessionWriter

    intr = default_intrinsics(64, 40)
    t0 = 1_000_000_000_000
    gt = t0 + 300_000 + np.arange(n_glove, dtype=np.int64) * 25_000_300
    ct = t0 + 5_400_000 + np.arange(n_cam, dtype=np.int64) * 100_000_300
    w = SessionWriter(path, camera_kind="depth", depth_shape=(40, 64), intrinsics=intr.to_dict())
    if n_glove:
        raw = (100 + 10 * np.arange(n_glove))[:, None, None] * np.ones((1, 24, 48))
        w.append_glove(raw.astype(np.uint16), gt, np.arange(n_glove))
    depth = (400 + 20 * np.arange(n_cam))[:, None, None] * np.ones((1, 40, 64))
    w.append_depth(depth.astype(np.uint16), ct, ct, np.arange(n_cam))
    w.close()
    return gt, ct


def _open_playback(qtbot, w, path):
    w.open_session(str(path))
    qtbot.waitUntil(lambda: w.source is not w.live_source, timeout=5000)
    return w.playback


@pytest.mark.parametrize("camera_only", [False, True])
def test_frame_step_buttons_advance_one_frame_per_click(qtbot, window, tmp_path, camera_only):
    w = window
    gt, ct = _write_session(tmp_path / "s.h5", n_glove=0 if camera_only else 12)
    pb = _open_playback(qtbot, w, tmp_path / "s.h5")
    src = pb.source
    index = src.camera_index if camera_only else src.glove_index
    n = len(ct) if camera_only else len(gt)
    seen = [index()]
    for _ in range(n + 2):                               # past the end: stays on the last
        qtbot.mouseClick(pb.next_button, QtCore.Qt.MouseButton.LeftButton)
        seen.append(index())
    assert seen == list(range(n)) + [n - 1] * 3, seen
    if camera_only:
        assert w.cloud._last_key[-1] == n - 1
    else:
        assert int(w.tactile._last_raw[0, 0]) == 100 + 10 * (n - 1)
        assert f"glove #{n - 1}" in pb.frame_label.text()
    back = []
    for _ in range(n + 1):
        qtbot.mouseClick(pb.prev_button, QtCore.Qt.MouseButton.LeftButton)
        back.append(index())
    assert back == list(range(n - 2, -1, -1)) + [0, 0], back


# ---- 4: a late listing of another folder ------------------------------------------------------
def test_browser_ignores_a_stale_listing(qtbot, window, tmp_path, monkeypatch):
    from capture.gui import session_browser as sb

    slow, empty = tmp_path / "slow", tmp_path / "empty"
    slow.mkdir()
    empty.mkdir()
    _write_session(slow / "a.h5")
    real = sb.list_sessions

    def listing(folder, *rest):
        if Path(folder) == slow:
            time.sleep(0.5)                              # the first refresh comes back last
        return real(folder, *rest)

    monkeypatch.setattr(sb, "list_sessions", listing)
    b = window.browser
    b.folder.setText(str(slow))
    t_slow = b.refresh()
    b.folder.setText(str(empty))
    t_empty = b.refresh()
    assert t_empty.wait(5), "empty"
    assert t_slow.wait(5), "slow"
    qtbot.wait(200)                                      # both results delivered
    assert b.table.topLevelItemCount() == 0 and b.summaries == []
    assert b.status.text() == f"0 session(s) in {empty}"


# ---- 5: a recording killed with kill -9 -------------------------------------------------------
_KILLED_RECORDER = """
import os, signal, sys
import numpy as np
from sessions.writer import SessionWriter
w = SessionWriter(sys.argv[1])
t = 10**12 + np.arange(20, dtype=np.int64) * 25_000_000
w.append_glove(np.full((20, 24, 48), 300, np.uint16), t, np.arange(20))
w.f.flush()
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_killed_recording_is_listed_as_interrupted(qtbot, window, tmp_path):
    from capture.gui.session_browser import INTERRUPTED

    part = tmp_path / "killed.h5.partial"
    p = subprocess.run([sys.executable, "-c", _KILLED_RECORDER, str(part)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == -9 and part.exists(), p.stderr
    b = window.browser
    b.folder.setText(str(tmp_path))
    b.refresh()
    qtbot.waitUntil(lambda: b.table.topLevelItemCount() == 1, timeout=5000)
    assert b.table.topLevelItem(0).text(1) == INTERRUPTED
    assert "capture validate --repair" in INTERRUPTED

    class Writing:                                       # this app's recorder writes the file
        def status(self):
            return type("S", (), {"path": str(part)})()

    # the window tells the browser which file its recorder writes (checked without running the
    # event loop: the recording panel's poll would read the stand-in's other fields)
    assert b.active_paths == window._files_being_written
    window.recording.recorder = Writing()
    try:
        assert window._files_being_written() == [str(part)]
    finally:
        window.recording.recorder = None
    b.active_paths = lambda: [str(part)]
    try:
        b.refresh()
        qtbot.waitUntil(lambda: b.table.topLevelItem(0) is not None
                        and b.table.topLevelItem(0).text(1) == "recording", timeout=5000)
    finally:
        b.active_paths = window._files_being_written
