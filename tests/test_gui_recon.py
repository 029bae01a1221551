"""The Reconstruction tab with real widgets offscreen (pytest-qt): a simulated session
reconstructed by the real pipeline (a tiny random-init net: the plumbing, files and drawing do
not depend on what the net learned), scrubbed and toggled; batch runs in a real child process,
cancelled, killed and resumed; near-live on a recording from the virtual glove and a replay
camera, with the recorder's frame counts checked.
"""
from __future__ import annotations

import os
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import PySide6  # noqa: F401  (a declared dependency: a broken install must fail, not skip)
from PySide6 import QtCore

from helpers import recon_data as R
from sessions.record_types import LIVE_READER_FLUSH_INTERVAL_S

pytestmark = pytest.mark.gui
FRAMES = R.FRAMES
BATCH_FRAMES = 36   # a resumed run must still be going when Cancel lands (12 frames could finish first)


@pytest.fixture(scope="module")
def sim_session(tiny_box_sim) -> Path:
    """A simulated box grasp imported as a session (read-only; ground truth included)."""
    return R.sessions_of(tiny_box_sim)[0]


@pytest.fixture(scope="module")
def reconstructed(tmp_path_factory, sim_session):
    """A copy of the simulated session, reconstructed."""
    from recon.reconstruct import reconstruct_session

    d = tmp_path_factory.mktemp("gui_recon")
    sp = d / sim_session.name
    shutil.copy(sim_session, sp)
    s = reconstruct_session(sp, config=R.fast_config(), model=R.model())
    assert s.status == "done" and s.frames == FRAMES, s
    return sp


def _select_all(w, folder):
    w.browser.folder.setText(str(folder))
    w.tabs.setCurrentWidget(w.browser)
    return w.browser.table


def _browse(qtbot, w, folder, n=1):
    table = _select_all(w, folder)
    qtbot.waitUntil(lambda: table.topLevelItemCount() == n, timeout=5000)
    table.setCurrentItem(table.topLevelItem(0))
    table.topLevelItem(0).setSelected(True)
    return table


def _colour_pixels(img: np.ndarray, rgb, tol: float = 0.12) -> int:
    """Pixels whose colour is a shade (any brightness) of ``rgb`` (0..1)."""
    c = img[..., :3].astype(float)
    norm = np.linalg.norm(c, axis=-1, keepdims=True)
    ref = np.asarray(rgb[:3], float)
    ref = ref / np.linalg.norm(ref)
    return int(((np.abs(c / np.maximum(norm, 1e-9) - ref).max(-1) < tol) & (norm[..., 0] > 40)).sum())


def test_open_scrub_toggle_and_play(qtbot, window, reconstructed):
    from capture.gui.recon_jobs import apply
    from capture.gui.recon_scene import MESH_COLORS
    from sessions.reconstruction import open_reconstruction, result_path

    w = window
    table = _browse(qtbot, w, reconstructed.parent)
    # the result file is not listed as a session, and its state is shown
    assert table.topLevelItem(0).text(0) == reconstructed.name
    assert table.topLevelItem(0).text(10) == f"complete ({FRAMES})"
    qtbot.mouseClick(w.browser.open_recon_button, QtCore.Qt.MouseButton.LeftButton)
    v = w.recon
    qtbot.waitUntil(lambda: v.data is not None, timeout=10000)
    assert w.tabs.currentWidget() is v
    assert v.slider.maximum() == FRAMES - 1 and "MPJPE" in v.frame_info.text()

    with open_reconstruction(result_path(reconstructed)) as r:
        T = v.data.T
        for i in (1, 0, 1):
            v.slider.setValue(i)                      # as a drag would
            sc = v.view_after.scene
            assert sc.key[1] == i
            assert np.allclose(sc.meshes["hand"][0], apply(T, r.hand(i).vertices), atol=1e-5)
            assert np.array_equal(sc.contact, r.contact(i))
            assert f"camera #{int(r.camera_index[i])}" in v.frame_label.text()
            assert all(c.value() == i + 1 for c in v.cursors)     # frames count from 1
        assert len(v.energy_curves["total"].getData()[0]) == FRAMES

        # before / after: different hands, side by side shows both views (the untrained
        # net's object can hide the hand: look at the hand alone)
        v.object_check.setChecked(False)
        v.points_check.setChecked(False)
        v.taxels_check.setChecked(False)
        img_after = v.view_after.image.image.copy()
        v.set_mode("before")
        sc = v.view_after.scene
        assert set(sc.meshes) >= {"hand_net"} and "hand" not in sc.meshes
        assert np.allclose(sc.meshes["hand_net"][0], apply(T, r.hand(1, refined=False).vertices), atol=1e-5)
        img_before = v.view_after.image.image
        skin, green = MESH_COLORS["hand"], MESH_COLORS["hand_net"]
        assert _colour_pixels(img_after, skin) > 20 and _colour_pixels(img_before, skin) < \
            _colour_pixels(img_after, skin)
        assert _colour_pixels(img_before, green) > 20 and _colour_pixels(img_after, green) == 0
        v.object_check.setChecked(True)
        assert "object" in v.view_after.scene.meshes       # the layer was hidden, not dropped
        v.mode_box.setCurrentIndex(v.mode_box.findData("side by side"))
        assert v.view_before.isVisible() and "hand_net" in v.view_before.scene.meshes
        assert "hand" in v.view_after.scene.meshes
        v.set_mode("both")
        assert {"hand", "hand_before"} <= set(v.view_after.scene.meshes)
        assert not v.view_before.isVisible()

    # play at 2x from the start: the timeline moves on its own and stops at the end
    v.seek(0)
    v.speed_box.setCurrentIndex(v.speed_box.findData(2.0))
    v.play_button.setChecked(True)
    qtbot.waitUntil(lambda: v.index == FRAMES - 1 and not v.play_button.isChecked(), timeout=5000)

    # playback in the Views tab draws the reconstruction's hand (before the ground truth's)
    w.open_session(str(reconstructed))
    qtbot.waitUntil(lambda: w.source is not w.live_source, timeout=10000)
    with open_reconstruction(result_path(reconstructed)) as r:
        ci = int(r.camera_index[1])
        m = w.source.meshes_fn(ci)
        assert np.allclose(m["hand"][0], apply(v.data.T, r.hand(1).vertices), atol=1e-5)


def test_batch_kill_resume_and_cancel(qtbot, window, tmp_path):
    """A run from the browser: frames appear while it runs; a worker killed with SIGKILL is a
    message, not a crash of the app, and leaves its flushed frames; Resume continues from them;
    Cancel stops after the current frame and leaves a resumable file."""
    from sessions.reconstruction import open_reconstruction, result_path

    w = window
    sp = R.points_session(tmp_path / "points.h5", frames=BATCH_FRAMES)
    v = w.recon
    v.model_path = str(R.checkpoint())
    v.config_overrides = R.fast_overrides(chunk=1, ik_iterations=2)
    _browse(qtbot, w, tmp_path)
    qtbot.mouseClick(w.browser.reconstruct_button, QtCore.Qt.MouseButton.LeftButton)
    assert w.tabs.currentWidget() is v and v.batch is not None
    job = v.batch
    qtbot.waitUntil(lambda: v.data is not None and v.data.frames >= 1, timeout=60000)
    assert v.view_after.frames_drawn >= 1                  # shown while the run goes on
    assert v.cancel_button.isEnabled() and not v.resume_button.isEnabled()
    os.kill(job.pid, signal.SIGKILL)
    qtbot.waitUntil(lambda: not job.running, timeout=10000)
    assert len(w.messages) == 1 and "killed by signal 9" in w.messages[-1].text()
    assert v.resume_button.isEnabled() and not v.cancel_button.isEnabled()
    with open_reconstruction(result_path(sp)) as r:      # every flushed frame is readable
        assert r.status == "partial" and 1 <= r.frames < BATCH_FRAMES
        first = r.frames

    qtbot.mouseClick(v.resume_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: v.data is not None and v.data.frames > first, timeout=60000)
    qtbot.mouseClick(v.cancel_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: not v.batch.running, timeout=30000)
    assert v.batch_results[0]["status"] == "cancelled", v.batch_results
    assert v.batch_results[0]["resumed_from"] == first
    with open_reconstruction(result_path(sp)) as r:
        assert r.status == "partial" and first < r.frames < BATCH_FRAMES
        assert list(r.camera_index) == list(range(r.frames))      # no frame lost or repeated
        n = r.frames
    assert v.data.frames == n and v.slider.maximum() == n - 1
    assert v.resume_button.isEnabled() and len(w.messages) == 1
    qtbot.waitUntil(lambda: w.browser.table.topLevelItemCount() == 1 and
                    w.browser.table.topLevelItem(0).text(10) == f"partial ({n})", timeout=5000)


def _nice_of(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat[stat.rindex(")") + 2:].split()[16])     # field 19: nice


@pytest.mark.serial     # a latency bound: run alone, not beside another test
def test_nearlive_while_recording(qtbot, window, tmp_path, sim_session):
    """Virtual glove (40 Hz, pty) + a replay camera of the simulated session (30 fps, looped)
    recorded by the app with near-live on: frames come back with their latency, the worker runs
    niced, the recording loses nothing."""
    from sessions.reader import Session
    from sessions.sources import SOURCES

    w = window
    with Session(sim_session) as s:
        a = s.f["hot"].attrs
        norm = (tuple(float(x) for x in a["norm_centre_m"]), float(a["norm_scale_m"]))
    v = w.recon
    v.model_path = str(R.checkpoint())
    v.config_overrides = R.fast_overrides(hot_normalisation=norm, ik_iterations=2)
    v.nearlive_check.setChecked(True)
    w.devices.set_glove_spec("emulated")
    w.hub.connect_glove("emulated")
    cam = SOURCES.open(f"replay:{sim_session}", "camera", rate_hz=30.0, loop=True)
    cam.start()
    w.hub.camera, w.hub.camera_spec = cam, f"replay:{sim_session}"
    qtbot.waitUntil(lambda: w.hub.glove is not None and w.hub.glove.latest() is not None, timeout=10000)
    w.recording.folder.setText(str(tmp_path))
    w.recording.name.setText("nearlive")
    w.recording.toggle()
    qtbot.waitUntil(lambda: w.recording.is_recording, timeout=10000)
    qtbot.waitUntil(lambda: v.nearlive is not None and "pid" in v.nearlive_info, timeout=60000)
    want = min(os.nice(0) + 10, 19)                      # at least 10 nicer than the app
    assert v.nearlive_info["nice"] >= want and _nice_of(v.nearlive.pid) >= want
    qtbot.waitUntil(lambda: v.nearlive_frames >= 2 and v.nearlive_last is not None, timeout=60000)
    st = v.nearlive_stats()
    assert st["latency_p50_s"] is not None and 0 < st["latency_p50_s"] < 30
    assert "behind live" in v.latency_label.text()
    assert "hand" in v.view_after.scene.meshes and v.view_after.scene.points is not None
    t_live = time.monotonic_ns()
    assert v.nearlive_last["t_frame_ns"] <= t_live
    # record over a second whatever the worker's speed (a fast worker returns its frames early)
    qtbot.waitUntil(lambda: w.recording.last_status is not None
                    and w.recording.last_status.streams["glove"].frames > 60, timeout=20000)
    w.recording.toggle()
    qtbot.waitUntil(lambda: not w.recording.is_recording and not w.recording._busy, timeout=20000)
    qtbot.waitUntil(lambda: not v.nearlive.running, timeout=15000)
    assert "near-live ended" in v.latency_label.text(), v.latency_label.text()
    st = w.recording.last_status
    assert {n: s.dropped for n, s in st.streams.items()} == {"glove": 0, "camera": 0}
    with Session(tmp_path / "nearlive.h5") as s:
        assert len(s.glove) > 40 and len(s.camera) > 30
        assert np.array_equal(np.diff(s.glove.seq), np.ones(len(s.glove) - 1))
        # a file followed live is flushed often enough for the reader to keep up
        assert s.config["recorder"]["flush_interval_s"] == LIVE_READER_FLUSH_INTERVAL_S
    # the near-live worker refines as `capture reconstruct` streams (the numpy refinement keeps
    # up with the default iterations); the rest as configured
    cfg = v.nearlive_config
    from recon.force_opt import ForceOptConfig
    from recon.reconstruct.config import ReconstructConfig

    fo = ReconstructConfig.from_dict(cfg).force_opt_config()
    assert fo.stream_iterations == ForceOptConfig().stream_iterations and fo.backend == "numpy"
    assert cfg["ik_iterations"] == 2
    assert not w.messages
    cam.close()
    # without near-live the recorder keeps its default flush cadence
    v.nearlive_check.setChecked(False)
    assert w.recording.followed_live is False


def test_screenshot_of_the_reconstruction_tab(reconstructed, tmp_path):
    """`capture gui --open S.h5 --screenshot` in a real subprocess, offscreen: the tab shows
    the reconstruction (hand and object meshes rasterised by the 2-D fallback)."""
    import subprocess
    import sys

    from PySide6 import QtGui

    out = tmp_path / "recon.png"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    p = subprocess.run([sys.executable, "-m", "capture", "gui", "--open", str(reconstructed),
                        "--screenshot", str(out), "--after", "0.2", "--sessions", str(tmp_path)],
                       env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert f"reconstruction: {FRAMES} frame(s) of {reconstructed.name}" in p.stdout
    img = QtGui.QImage(str(out))
    assert (img.width(), img.height()) == (1480, 900)
    colors = {img.pixel(x, y) for x in range(480, 1050, 5) for y in range(120, 780, 5)}
    assert len(colors) > 50                              # meshes shaded, not a blank plot


def test_bad_open_and_model_are_one_line_errors(tmp_path):
    from helpers import assert_one_line_error, run_capture

    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    assert_one_line_error(run_capture("gui", "--open", tmp_path / "none.h5", env=env))
    assert_one_line_error(run_capture("gui", "--model", tmp_path / "none.safetensors", env=env))
    p = run_capture("gui", "--tab", "nowhere", env=env)
    assert p.returncode != 0 and "--tab" in p.stderr and "Traceback" not in p.stderr


def test_title_says_the_mode_that_ran_and_the_runs_warnings(qtbot, window, tmp_path):
    """A camera-only session without extrinsics was asked for 'tactile' and ran 'fixed': the
    title says 'fixed' and shows the run's warnings (all of them in its tooltip)."""
    from recon.reconstruct import reconstruct_session
    from sessions.reconstruction import result_path

    sp = R.points_session(tmp_path / "camonly.h5", frames=2, glove=False)
    s = reconstruct_session(sp, config=R.fast_config(refine="tactile"), model=R.model())
    assert s.status == "done", s.reason
    v = window.recon
    v.open(str(result_path(sp)))
    qtbot.waitUntil(lambda: v.data is not None and v.data.result_path == result_path(sp),
                    timeout=10000)
    text, tip = v.title.text(), v.title.toolTip()
    assert "refine <i>fixed</i>" in text and "no camera extrinsics" in text, text
    assert "(and 1 more: hover)" in text
    assert "no camera extrinsics" in tip and "no glove stream" in tip, tip
