"""Regression tests of the Reconstruction tab's batch controls (real widgets offscreen, real
child processes): a run started before the fork server has preloaded does not wait for it on
the GUI thread; a Cancel that lands before the first session says so; Resume continues a
partial result that another run left (the message says Resume does) and is not offered for a
damaged result that only Redo can replace."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import PySide6  # noqa: F401  (a declared dependency: a broken install must fail, not skip)
from PySide6 import QtCore

from helpers import recon_data as R

pytestmark = pytest.mark.gui
ROOT = Path(__file__).resolve().parents[1]


# ---- 1: Reconstruct right after the app opened ------------------------------------------------
EARLY_RUN = r"""
import json, sys, time
sys.path.insert(0, sys.argv[2])
from capture.gui.app import dispose_window, make_app
from capture.gui.main_window import MainWindow
from capture.gui import recon_worker
from helpers import recon_data as R

def main():
    sp = R.points_session(sys.argv[1] + "/early.h5", frames=2)
    app = make_app()
    win = MainWindow(sessions_dir=sys.argv[1], use_gl=False)
    win.show()
    v = win.recon
    v.model_path = str(R.checkpoint())
    over = R.fast_config().to_dict()
    over.pop("model")
    v.config_overrides = over
    out = {"ready_before": recon_worker.server_ready()}
    job = v.run_batch([str(sp)])
    out["pid_at_return"] = job.pid       # None: the child was not started (waited for) here
    out["cancel_enabled"] = v.cancel_button.isEnabled()
    t_end = time.monotonic() + 120
    while job.running and time.monotonic() < t_end:
        app.processEvents()
        time.sleep(0.01)
    out["status"] = v.batch_results.get(0, {}).get("status")
    out["messages"] = [m.text() for m in win.messages]
    win.close()
    dispose_window(app, win)
    print(json.dumps(out))

if __name__ == "__main__":
    main()
"""


def test_reconstruct_before_the_server_preloaded_does_not_block(tmp_path):
    """Reconstruct clicked while the fork server still imports torch: run_batch returns
    without starting the child (Process.start() would wait ~2 s for the preload on the GUI
    thread, as it did), and the child starts from the event loop once the server is ready."""
    script = tmp_path / "early.py"
    script.write_text(EARLY_RUN)
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    p = subprocess.run([sys.executable, str(script), str(tmp_path), str(ROOT / "tests")],
                       env=env, capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["ready_before"] is False                  # the preload was still going
    assert out["pid_at_return"] is None, out             # started later, from the event loop
    assert out["cancel_enabled"] is True                 # the run counts as started
    assert out["status"] == "done" and out["messages"] == [], out
    assert "Traceback" not in p.stderr, p.stderr[-2000:]


# ---- 2: Cancel before the first session ---------------------------------------------------------
def test_cancel_before_the_first_session_says_cancelled(qtbot, window, tmp_path):
    v = window.recon
    sp = R.points_session(tmp_path / "c.h5", frames=2)
    v.model_path = str(R.checkpoint())
    v.config_overrides = R.fast_overrides()
    job = v.run_batch([str(sp)])
    qtbot.mouseClick(v.cancel_button, QtCore.Qt.MouseButton.LeftButton)   # the model loads
    assert R.wait_batch(qtbot, v, job) == {}                     # no session began
    assert v.progress.format() == "cancelled: 1 not run", v.progress.format()  # was "finished"
    assert v.resume_button.isEnabled() and not window.messages
    qtbot.mouseClick(v.resume_button, QtCore.Qt.MouseButton.LeftButton)
    assert R.wait_batch(qtbot, v, v.batch)["status"] == "done"
    assert v.progress.format() == "finished: 1 done"


# ---- 3: Resume of a partial result another run left; not of a damaged one ------------------
def test_resume_is_offered_when_the_message_says_so(qtbot, window, tmp_path):
    """A partial result left by an earlier run (another app, `capture reconstruct`): the
    tab's run skips it saying Resume continues it, and Resume is enabled and continues it
    (was: disabled, so the advice could not be followed). A damaged result: only Redo."""
    from recon.reconstruct import reconstruct_session
    from sessions.reconstruction import open_reconstruction, result_path

    w = window
    v = w.recon
    sp = R.points_session(tmp_path / "p.h5", frames=4)
    calls = {"n": 0}

    def cancel() -> bool:
        calls["n"] += 1
        return calls["n"] >= 2

    s = reconstruct_session(sp, config=R.fast_config(chunk=1), cancel=cancel, model=R.model())
    assert s.status == "cancelled" and s.frames == 2, s
    v.model_path = str(R.checkpoint())
    v.config_overrides = R.fast_overrides(chunk=1)
    r = R.wait_batch(qtbot, v, v.run_batch([str(sp)]))
    assert r["status"] == "skipped" and r["remedy"] == "resume_or_restart", r
    assert len(w.messages) == 1 and "Resume continues it" in w.messages[-1].text()
    assert v.resume_button.isEnabled() and v.redo_button.isEnabled()
    qtbot.mouseClick(v.resume_button, QtCore.Qt.MouseButton.LeftButton)
    r = R.wait_batch(qtbot, v, v.batch)
    assert r["status"] == "done" and r["resumed_from"] == 2, r
    with open_reconstruction(result_path(sp)) as res:
        assert res.status == "complete" and list(res.camera_index) == [0, 1, 2, 3]
    assert not v.resume_button.isEnabled()

    v.close_data()
    result_path(sp).write_bytes(b"not a result" * 64)
    r = R.wait_batch(qtbot, v, v.run_batch([str(sp)]))
    assert r["status"] == "failed" and r["remedy"] == "replace", r
    assert "Redo replaces it" in w.messages[-1].text()
    assert not v.resume_button.isEnabled() and v.redo_button.isEnabled()
