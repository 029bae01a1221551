"""Regression tests of the desktop app (real widgets offscreen, real child processes): the fork
server of the reconstruction jobs started early and off the GUI thread, Redo and the output
folder of the Reconstruction tab, Cancel of the tare, frame numbers of the tab's plots, and
the offscreen platform's harmless warnings kept off stderr."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import PySide6  # noqa: F401  (a declared dependency: a broken install must fail, not skip)
from PySide6 import QtCore, QtWidgets

from helpers import recon_data as R

pytestmark = pytest.mark.gui
ROOT = Path(__file__).resolve().parents[1]


def _script(code: str, *args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter (the fork server is one per process), offscreen."""
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


# ---- 1: the fork server starts with the app, in the background --------------------------------
FIRST_JOB = r"""
import json, sys, time
from multiprocessing import forkserver
from capture.gui.app import dispose_window, make_app
from capture.gui.main_window import MainWindow
from capture.gui import recon_worker
from capture.gui.recon_jobs import ready

app = make_app()
win = MainWindow(sessions_dir=sys.argv[1], use_gl=False)
win.show()
out = {"ready_when_shown": recon_worker.server_ready()}
t_end = time.monotonic() + 120
while not recon_worker.server_ready() and time.monotonic() < t_end:
    app.processEvents()
    time.sleep(0.02)
out["ready"] = recon_worker.server_ready()
out["server_before"] = forkserver._forkserver._forkserver_pid
job = recon_worker.ProcessJob(ready, name="first job")
ended = []
job.ended.connect(ended.append)
job.start()
out["server_after"] = forkserver._forkserver._forkserver_pid
while not ended and time.monotonic() < t_end:
    app.processEvents()
    time.sleep(0.02)
out["ended"] = ended
win.close()
dispose_window(app, win)
print(json.dumps(out))
"""


def test_fork_server_is_preloaded_before_the_first_job(tmp_path):
    """The window starts the fork server in the background: building and showing it does not
    wait for the server's preload (torch), which is over before any job exists; the first
    job is forked by that server (was: the server started in the first job's start(), on
    the GUI thread, which then waited ~2 s for the preload)."""
    p = _script(FIRST_JOB, str(tmp_path))
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["ready_when_shown"] is False      # the GUI thread did not wait for the preload
    assert out["ready"] is True and out["server_before"]
    assert out["server_after"] == out["server_before"]   # the first job used the running server
    assert out["ended"] == [0]
    assert "Traceback" not in p.stderr, p.stderr


QUIT_EARLY = r"""
import sys
from PySide6 import QtCore
from capture.gui.app import dispose_window, make_app
from capture.gui.main_window import MainWindow

app = make_app()
win = MainWindow(sessions_dir=sys.argv[1], use_gl=False)
win.show()
for _ in range(20):
    app.processEvents()
QtCore.qWarning("vitam test: a real warning")
win.close()                  # the fork server is still preloading (torch takes seconds)
dispose_window(app, win)
"""


def test_quit_while_the_server_preloads_and_no_offscreen_noise(tmp_path):
    """Closing the window while the fork server still preloads: exit 0, nothing on stderr but
    the one real warning (the offscreen platform's 'This plugin does not support
    propagateSizeHints()' lines, printed for every window shown, are dropped)."""
    p = _script(QUIT_EARLY, str(tmp_path))
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    assert p.stderr.strip().splitlines() == ["vitam test: a real warning"], p.stderr


# ---- 2: Redo and the output folder -------------------------------------------------------------
def _no_flags(text: str) -> None:
    assert "--" not in text, text


def test_redo_replaces_the_result_in_the_output_folder(qtbot, window, tmp_path):
    """Runs go to the tab's output folder; a complete result is kept (said without CLI
    flags); Redo asks, Cancel runs nothing, Redo replaces the result and the view follows the
    new file."""
    from sessions.reconstruction import open_reconstruction, result_path

    w = window
    v = w.recon
    sp = R.points_session(tmp_path / "s.h5", frames=3)
    out = tmp_path / "results"
    v.model_path = str(R.checkpoint())
    v.config_overrides = R.fast_overrides()
    v.out_edit.setText(str(out))
    assert not v.redo_button.isEnabled()                 # nothing to redo yet
    assert R.wait_batch(qtbot, v, v.run_batch([str(sp)]))["status"] == "done"
    rp = result_path(sp, out)
    assert rp.exists() and not result_path(sp).exists()  # in the output folder, not beside
    # the Sessions tab's Reconstruction column finds it there too
    w.browser.folder.setText(str(tmp_path))
    assert w.browser.refresh().wait(10)
    qtbot.waitUntil(lambda: [d.get("reconstruction") for d in w.browser.summaries]
                    == ["complete (3)"], timeout=5000)

    # again: up to date, the status says how to redo it in the tab's words
    assert R.wait_batch(qtbot, v, v.run_batch([str(sp)]))["status"] == "up-to-date"
    assert "Redo" in v.batch_status.text()
    _no_flags(v.batch_status.text())
    # other settings: skipped, one message in the tab's words
    v.config_overrides = R.fast_overrides(force_opt={"iterations": 5})
    assert R.wait_batch(qtbot, v, v.run_batch([str(sp)]))["status"] == "skipped"
    assert len(w.messages) == 1
    text = w.messages[-1].text()
    assert "Redo" in text and "output folder" in text, text
    _no_flags(text)

    inode = os.stat(rp).st_ino
    qtbot.waitUntil(lambda: v.redo_button.isEnabled(), timeout=5000)
    qtbot.mouseClick(v.redo_button, QtCore.Qt.MouseButton.LeftButton)
    box = v.redo_box
    assert isinstance(box, QtWidgets.QMessageBox) and box.isVisible()
    assert rp.name in box.text() and str(out) in box.text()
    qtbot.mouseClick(box.button(QtWidgets.QMessageBox.StandardButton.Cancel),
                     QtCore.Qt.MouseButton.LeftButton)
    assert not v.batch.running and os.stat(rp).st_ino == inode     # Cancel: nothing ran

    box = v.redo()
    redo = [b for b in box.buttons() if b.text() == "Redo"]
    assert len(redo) == 1
    qtbot.mouseClick(redo[0], QtCore.Qt.MouseButton.LeftButton)
    r = R.wait_batch(qtbot, v, v.batch)
    assert r["status"] == "done" and r["resumed_from"] == 0, r
    assert os.stat(rp).st_ino != inode                              # replaced
    with open_reconstruction(rp) as res:
        assert res.status == "complete" and res.frames == 3
        assert res.config["force_opt"]["iterations"] == 5           # made with the new settings
    qtbot.waitUntil(lambda: v.data is not None and v.data.frames == 3, timeout=10000)
    assert v.data.result_path == rp and v.data.config.force_opt["iterations"] == 5
    assert len(w.messages) == 1


def test_every_remedy_in_the_tabs_words_and_in_the_commands_flags():
    """Each remedy the pipeline can give is said with the tab's buttons in the GUI and with the
    command's flags in the CLI; a reason without a remedy passes unchanged."""
    from capture.commands.reconstruct import CLI_REMEDY
    from capture.gui.recon_view import UI_REMEDY, ui_reason
    from recon.reconstruct import REMEDIES

    keys = set(REMEDIES) - {""}
    assert set(UI_REMEDY) == keys and set(CLI_REMEDY) == keys
    for remedy in keys:
        text = ui_reason({"reason": "a partial result exists (3 frames)", "remedy": remedy})
        assert text.startswith("a partial result exists (3 frames); "), text
        _no_flags(text)
        assert "Redo" in text or "Resume" in text, text
        assert "--force" in CLI_REMEDY[remedy] or "--resume" in CLI_REMEDY[remedy]
    assert ui_reason({"reason": "not a ViTaM session", "remedy": ""}) == "not a ViTaM session"


# ---- 3: Cancel of the tare ---------------------------------------------------------------------
def test_tare_cancel_stops_and_keeps_the_calibration(qtbot, window, tmp_path):
    w = window
    tab = w.calib_tab
    before = w.calibration
    w.devices.set_glove_spec("emulated")
    qtbot.mouseClick(w.devices.glove_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w.hub.glove is not None and w.hub.glove.latest() is not None,
                    timeout=10000)
    files = sorted(tmp_path.rglob("*"))
    assert not tab.tare_cancel_button.isEnabled()
    tab.tare_seconds.setValue(30.0)
    task = tab.start_tare()
    assert task is not None and tab.tare_cancel_button.isEnabled()
    qtbot.waitUntil(lambda: tab.tare_progress.value() > 0, timeout=10000)   # recording
    qtbot.mouseClick(tab.tare_cancel_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: task.finished.is_set() and tab.tare_task is None, timeout=5000)
    assert tab.tare_progress.value() == 0 and "cancelled" in tab.tare_label.text()
    assert tab.tare_button.isEnabled() and not tab.tare_cancel_button.isEnabled()
    assert w.calibration is before and tab.tare_result is None and w.tactile.calib is before
    assert not w.messages                                 # a cancel is not an error
    assert sorted(tmp_path.rglob("*")) == files           # nothing written
    # the tab still tares
    tab.tare_seconds.setValue(0.5)
    tab.start_tare()
    qtbot.waitUntil(lambda: tab.tare_result is not None, timeout=10000)
    assert w.calibration is not before and w.calibration.tare is not None


# ---- 4: the plots count frames from 1 ---------------------------------------------------------
def test_plots_number_frames_as_the_timeline(qtbot, window, tmp_path):
    from recon.reconstruct import reconstruct_session
    from sessions.reconstruction import result_path

    sp = R.points_session(tmp_path / "p.h5", frames=3)
    assert reconstruct_session(sp, config=R.fast_config(), model=R.model()).status == "done"
    v = window.recon
    v.open(str(result_path(sp)))
    qtbot.waitUntil(lambda: v.data is not None, timeout=10000)
    for c in (*v.energy_curves.values(), v.pairs_curve, v.change_curve):
        assert list(c.getData()[0]) == [1.0, 2.0, 3.0]
    for i in (0, 2, 1):
        v.seek(i)
        assert v.frame_label.text().startswith(f"frame {i + 1} / 3")
        assert f"frame {i + 1}</b>" in v.frame_info.text()
        assert all(c.value() == i + 1 for c in v.cursors)
    lo, hi = v.energy_plot.viewRange()[0]
    assert lo < 1 < 3 < hi and lo > 0.5                   # frame 0 is not on the axis
    assert np.isfinite(lo)


# ---- 5: how often the network reads each frame -------------------------------------------------
def test_runs_started_here_read_each_frame_as_often_as_chosen(qtbot, window, tmp_path):
    """The tab's Network choice is the run's ``turns`` (stored in the result's config);
    near-live always reads once."""
    from capture.gui.recon_view import TURN_CHOICES
    from sessions.reconstruction import open_reconstruction, result_path

    v = window.recon
    assert [v.turns_box.itemData(i) for i in range(v.turns_box.count())] == \
        [n for n, _ in TURN_CHOICES]
    assert v.run_config()["turns"] == 1                       # the default: one reading
    v.turns_box.setCurrentIndex(v.turns_box.findData(2))
    assert v.run_config()["turns"] == 2
    assert v.run_config(turns=1)["turns"] == 1                # what near-live asks for
    sp = R.points_session(tmp_path / "t.h5", frames=2)
    v.model_path = str(R.checkpoint())
    over = R.fast_overrides()
    over.pop("turns")
    v.config_overrides = over
    assert R.wait_batch(qtbot, v, v.run_batch([str(sp)]))["status"] == "done"
    with open_reconstruction(result_path(sp)) as res:
        assert res.config["turns"] == 2 and res.frames == 2
