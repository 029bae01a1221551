"""Calibration tab: tare (with a progress bar), dead-taxel view, load/save a calibration file,
the glove <-> camera time-offset estimate from a session, and the camera extrinsics.

The procedures are the library's, the same ones ``capture calibrate`` runs: the tab builds a
``calib.tare_job.TareJob`` / ``sessions.calibrate.SyncJob`` / ``calib.extrinsics_job.ExtrinsicsJob``
from its controls and runs ``sessions.calibrate.run_tare`` / ``run_time_sync`` /
``run_extrinsics`` in background tasks, then shows the results.
The calibration in use is the app's (``MainWindow.calibration``): it is the tare's base (its
curves and rest levels), the views draw with it and new recordings snapshot it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from calib.extrinsics_job import DEFAULT_BOARD, ExtrinsicsJob
from drivers.oak import is_oak_spec
from calib.tare_job import TareJob
from drivers.errors import CalibrationError, first_line
from drivers.glove_convert import GloveCalibration, default_calibration
from drivers.glove_layout import default_layout
from drivers.glove_spec import COLS, ROWS
from sessions.calibrate import SyncJob, run_extrinsics, run_tare, run_time_sync

from .workers import run_in_background

REASON_COLORS = {"ok": (34, 120, 60), "dead": (90, 90, 90), "stuck": (230, 160, 40),
                 "noisy": (220, 60, 60), "none": (38, 40, 46), "masked": (200, 80, 200)}


def mask_image(layout, mask: np.ndarray | None, reasons: dict | None = None) -> np.ndarray:
    """(24, 48, 4) uint8: green = live taxel, grey = dead, orange = stuck, red = noisy,
    purple = masked (reason unknown, e.g. loaded from a file), dark = no taxel."""
    img = np.zeros((ROWS, COLS, 4), np.uint8)
    img[..., 3] = 255
    img[...] = (*REASON_COLORS["none"], 255)
    img[layout.connected] = (*REASON_COLORS["ok"], 255)
    if mask is not None:
        img[mask & layout.connected] = (*REASON_COLORS["masked"], 255)
    for (r, c), why in (reasons or {}).items():
        img[r, c] = (*REASON_COLORS.get(why, REASON_COLORS["masked"]), 255)
    return img


class CalibrationTab(QtWidgets.QWidget):
    """Signals ``calibration_changed(GloveCalibration)`` when the app's calibration changes."""

    calibration_changed = QtCore.Signal(object)

    def __init__(self, window) -> None:
        super().__init__()
        self.window = window
        self.tare_result = None
        self.tare_task = None
        self.sync_result = None
        self.extrinsics_result = None
        self.layout_ = default_layout()

        # ---- tare -----------------------------------------------------------------------------
        tare_box = QtWidgets.QGroupBox("Tare (glove at rest, unloaded)")
        self.tare_seconds = QtWidgets.QDoubleSpinBox()
        self.tare_seconds.setRange(0.5, 60.0)
        self.tare_seconds.setValue(3.0)
        self.tare_seconds.setSuffix(" s")
        self.tare_button = QtWidgets.QPushButton("Tare now")
        self.tare_button.clicked.connect(self.start_tare)
        self.tare_cancel_button = QtWidgets.QPushButton("Cancel")
        self.tare_cancel_button.setToolTip("Stop the tare: nothing is kept, the calibration in "
                                           "use stays as it was")
        self.tare_cancel_button.setEnabled(False)
        self.tare_cancel_button.clicked.connect(self.cancel_tare)
        self.tare_progress = QtWidgets.QProgressBar()
        self.tare_progress.setRange(0, 100)
        self.tare_progress.setValue(0)
        self.tare_recording = QtWidgets.QLineEdit()
        self.tare_recording.setPlaceholderText("the connected glove (or a recording: .npz / .h5)")
        tare_browse = QtWidgets.QToolButton(text="\u2026")
        tare_browse.clicked.connect(self._tare_browse)
        self.tare_start = QtWidgets.QDoubleSpinBox()
        self.tare_start.setRange(0.0, 1e6)
        self.tare_start.setSuffix(" s")
        self.tare_start.setToolTip("where the rest starts in a session recording (.h5), seconds "
                                   "from its first glove frame")
        self.tare_drift = QtWidgets.QCheckBox("track drift in sessions recorded with it")
        self.tare_drift.setToolTip("store drift-tracker settings in the calibration (calib.drift): "
                                   "each region's baseline follows slow drift while unloaded")
        self.tare_label = QtWidgets.QLabel("Keep the hand still and unloaded while the tare runs.")
        self.tare_label.setWordWrap(True)
        tl = QtWidgets.QGridLayout(tare_box)
        tl.addWidget(QtWidgets.QLabel("Frames from"), 0, 0)
        tl.addWidget(self.tare_recording, 0, 1)
        tl.addWidget(tare_browse, 0, 2)
        tl.addWidget(QtWidgets.QLabel("Duration"), 1, 0)
        tl.addWidget(self.tare_seconds, 1, 1)
        tl.addWidget(self.tare_button, 1, 2)
        tl.addWidget(QtWidgets.QLabel("Start"), 2, 0)
        tl.addWidget(self.tare_start, 2, 1)
        tl.addWidget(self.tare_cancel_button, 2, 2)
        tl.addWidget(self.tare_drift, 3, 0, 1, 3)
        tl.addWidget(self.tare_progress, 4, 0, 1, 3)
        tl.addWidget(self.tare_label, 5, 0, 1, 3)

        # ---- file -----------------------------------------------------------------------------
        file_box = QtWidgets.QGroupBox("Calibration file")
        self.calib_label = QtWidgets.QLabel("built-in default table")
        self.calib_label.setWordWrap(True)
        load = QtWidgets.QPushButton("Load\u2026")
        load.clicked.connect(self._load_dialog)
        save = QtWidgets.QPushButton("Save as\u2026")
        save.clicked.connect(self._save_dialog)
        reset = QtWidgets.QPushButton("Built-in default")
        reset.clicked.connect(self.reset_calibration)
        fl = QtWidgets.QGridLayout(file_box)
        fl.addWidget(self.calib_label, 0, 0, 1, 3)
        fl.addWidget(load, 1, 0)
        fl.addWidget(save, 1, 1)
        fl.addWidget(reset, 1, 2)

        # ---- time offset ---------------------------------------------------------------------
        sync_box = QtWidgets.QGroupBox("Glove \u2194 camera time offset")
        self.sync_path = QtWidgets.QLineEdit()
        self.sync_path.setPlaceholderText("session file with a tap/press seen by both streams")
        browse = QtWidgets.QToolButton(text="\u2026")
        browse.clicked.connect(self._sync_browse)
        self.sync_button = QtWidgets.QPushButton("Estimate")
        self.sync_button.clicked.connect(lambda: self.estimate_offset(self.sync_path.text()))
        self.sync_write = QtWidgets.QCheckBox("write it into the session")
        self.sync_out = QtWidgets.QLineEdit()
        self.sync_out.setPlaceholderText("also save a time-offset file (optional)")
        self.sync_label = QtWidgets.QLabel("")
        self.sync_label.setWordWrap(True)
        sl = QtWidgets.QGridLayout(sync_box)
        sl.addWidget(self.sync_path, 0, 0)
        sl.addWidget(browse, 0, 1)
        sl.addWidget(self.sync_button, 0, 2)
        sl.addWidget(self.sync_write, 1, 0, 1, 3)
        sl.addWidget(self.sync_out, 2, 0, 1, 3)
        sl.addWidget(self.sync_label, 3, 0, 1, 3)

        # ---- extrinsics -----------------------------------------------------------------------
        ext_box = QtWidgets.QGroupBox("Camera \u2192 table extrinsics")
        self.ext_input = QtWidgets.QLineEdit()
        self.ext_input.setPlaceholderText("camera (oak, replay:PATH, synthetic) or a file: "
                                          "points .npy, board image, extrinsics .json")
        self.ext_method = QtWidgets.QComboBox()
        self.ext_method.addItems(["auto", "board", "plane"])
        self.ext_board = QtWidgets.QLineEdit(DEFAULT_BOARD)
        self.ext_intrinsics = QtWidgets.QLineEdit()
        self.ext_intrinsics.setPlaceholderText("fx,fy,cx,cy (pixels; for a board image)")
        self.ext_out = QtWidgets.QLineEdit()
        self.ext_out.setPlaceholderText("extrinsics file to write (optional)")
        self.ext_write = QtWidgets.QLineEdit()
        self.ext_write.setPlaceholderText("also store in this finished session (.h5, optional)")
        self.ext_button = QtWidgets.QPushButton("Estimate")
        self.ext_button.clicked.connect(self.estimate_extrinsics)
        self.ext_label = QtWidgets.QLabel("")
        self.ext_label.setWordWrap(True)
        el = QtWidgets.QGridLayout(ext_box)
        el.addWidget(self.ext_input, 0, 0, 1, 2)
        el.addWidget(self.ext_button, 0, 2)
        el.addWidget(QtWidgets.QLabel("Method"), 1, 0)
        el.addWidget(self.ext_method, 1, 1)
        el.addWidget(QtWidgets.QLabel("Board"), 2, 0)
        el.addWidget(self.ext_board, 2, 1, 1, 2)
        el.addWidget(QtWidgets.QLabel("Intrinsics"), 3, 0)
        el.addWidget(self.ext_intrinsics, 3, 1, 1, 2)
        el.addWidget(self.ext_out, 4, 0, 1, 3)
        el.addWidget(self.ext_write, 5, 0, 1, 3)
        el.addWidget(self.ext_label, 6, 0, 1, 3)

        left = QtWidgets.QVBoxLayout()
        left.addWidget(tare_box)
        left.addWidget(file_box)
        left.addWidget(sync_box)
        left.addWidget(ext_box)
        left.addStretch(1)

        # ---- dead-taxel view -----------------------------------------------------------------
        self.mask_view = pg.GraphicsLayoutWidget()
        plot = self.mask_view.addPlot(title="Taxel mask")
        plot.setAspectLocked(True)
        plot.invertY(True)
        plot.setMouseEnabled(False, False)
        plot.hideButtons()
        self.mask_item = pg.ImageItem(axisOrder="row-major")
        plot.addItem(self.mask_item)
        self.mask_summary = QtWidgets.QLabel("")
        legend = QtWidgets.QLabel(
            "<span style='color:#22783c'>&#9632;</span> live &nbsp; "
            "<span style='color:#5a5a5a'>&#9632;</span> dead &nbsp; "
            "<span style='color:#e6a028'>&#9632;</span> stuck &nbsp; "
            "<span style='color:#dc3c3c'>&#9632;</span> noisy &nbsp; "
            "<span style='color:#c850c8'>&#9632;</span> masked (from file) &nbsp; "
            "<span style='color:#26282e'>&#9632;</span> no taxel")
        right = QtWidgets.QVBoxLayout()
        right.addWidget(self.mask_view, 1)
        right.addWidget(legend)
        right.addWidget(self.mask_summary)

        lay = QtWidgets.QHBoxLayout(self)
        lw = QtWidgets.QWidget()
        lw.setLayout(left)
        scroll = QtWidgets.QScrollArea()   # four boxes outgrow a small window's height
        scroll.setWidget(lw)
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QtWidgets.QFrame.Shape.NoFrame)
        scroll.setMaximumWidth(540)
        lay.addWidget(scroll)
        lay.addLayout(right, 1)
        self.show_calibration(window.calibration)

    # ---- display ------------------------------------------------------------------------------
    def show_calibration(self, calib, reasons: dict | None = None) -> None:
        mask = calib.mask
        self.mask_item.setImage(mask_image(self.layout_, mask, reasons), autoLevels=False)
        self.mask_item.setRect(QtCore.QRectF(0, 0, COLS, ROWS))
        n_masked = int((mask & self.layout_.connected).sum()) if mask is not None else 0
        tare = "with tare" if calib.tare is not None else "no tare"
        self.mask_summary.setText(f"{n_masked} of {self.layout_.n_taxels} taxels masked; {tare}")
        src = calib.source or "built-in default table"
        self.calib_label.setText(f"in use: {src} ({tare}, {n_masked} masked)")

    def _apply(self, calib, reasons: dict | None = None) -> None:
        self.window.calibration = calib
        self.show_calibration(calib, reasons)
        self.calibration_changed.emit(calib)

    # ---- tare ----------------------------------------------------------------------------------
    def _tare_browse(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self, "Rest frames", "", "Recordings (*.npz *.h5);;All files (*)")
        if path:
            self.tare_recording.setText(path)

    def tare_job(self):
        """The TareJob of the controls, base = the calibration in use (None + a message when
        the controls do not make one)."""
        recording = self.tare_recording.text().strip() or None
        hub = self.window.hub
        if recording is None:
            if hub.glove is None:
                self.window.show_error("Tare", "Connect the glove first (Devices panel).")
                return None
            if self.window.recording.is_recording:
                self.window.show_error("Tare", "Stop the recording before taring.")
                return None
        try:
            return TareJob(glove=None if recording else (hub.glove_spec or str(hub.glove)),
                           recording=recording, seconds=float(self.tare_seconds.value()),
                           start_s=float(self.tare_start.value()), base=self.window.calibration,
                           drift=self.tare_drift.isChecked())
        except CalibrationError as e:
            self.window.show_error("Tare", first_line(e))
            return None

    def start_tare(self):
        job = self.tare_job()
        if job is None:
            return None
        glove = None if job.recording else self.window.hub.glove
        self.tare_button.setEnabled(False)
        self.tare_cancel_button.setEnabled(True)
        self.tare_progress.setValue(0)
        self.tare_label.setText("taring \u2026 keep the hand still" if glove is not None
                                else f"taring from {Path(job.recording).name} \u2026")

        def work(task):
            outcome = run_tare(job, glove=glove, progress=task.report,
                               cancelled=lambda: task.cancelled)
            # cancelled after the frames were in (a recording is read in one go): drop it
            return None if task.cancelled else outcome

        def finished(outcome):
            self.tare_task = None
            self.tare_button.setEnabled(True)
            self.tare_cancel_button.setEnabled(False)
            if outcome is None:
                self._tare_cancelled()
                return
            self.tare_result = outcome.result
            self.tare_progress.setValue(100)
            drift = "; drift tracking on" if outcome.calibration.drift else ""
            self.tare_label.setText(outcome.result.summary() + drift)
            self._apply(outcome.calibration, outcome.result.reasons)

        def failed(msg):
            cancelled = task.cancelled
            self.tare_task = None
            self.tare_button.setEnabled(True)
            self.tare_cancel_button.setEnabled(False)
            if cancelled:                 # the recording stopped at Cancel: not an error
                self._tare_cancelled()
                return
            self.tare_progress.setValue(0)
            self.tare_label.setText(f"tare failed: {msg}")
            self.window.show_error("Tare", msg)

        task = run_in_background(work, finished, failed,
                                 lambda f: self.tare_progress.setValue(int(round(100 * f))),
                                 name="tare")
        self.tare_task = task
        return task

    def cancel_tare(self) -> None:
        """Stop the running tare (within one 0.25 s recording step): nothing is kept and the
        calibration in use stays as it was."""
        if self.tare_task is not None:
            self.tare_task.cancel()
            self.tare_cancel_button.setEnabled(False)
            self.tare_label.setText("cancelling the tare \u2026")

    def _tare_cancelled(self) -> None:
        self.tare_progress.setValue(0)
        self.tare_label.setText("tare cancelled: the calibration in use is unchanged")

    # ---- files -----------------------------------------------------------------------------------
    def load_calibration(self, path: str) -> bool:
        try:
            calib = GloveCalibration.load(path)
        except Exception as e:
            self.window.show_error("Calibration", f"Cannot load {path}:\n{first_line(e)}")
            return False
        self._apply(calib)
        return True

    def _load_dialog(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self, "Load a glove calibration", "", "Calibration (*.json *.csv);;All files (*)")
        if path:
            self.load_calibration(path)

    def save_calibration(self, path: str) -> bool:
        """Write the calibration in use to ``path`` (atomically); a message box on failure."""
        try:
            self.window.calibration.save(path)
        except Exception as e:
            self.window.show_error("Calibration", f"Cannot save {path}:\n{first_line(e)}")
            return False
        return True

    def _save_dialog(self) -> None:
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Save the calibration", "calibration.json",
                                                        "Calibration (*.json)")
        if path:
            self.save_calibration(path)

    def reset_calibration(self) -> None:
        self._apply(default_calibration())

    # ---- time offset -------------------------------------------------------------------------------
    def _sync_browse(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Session", "", "Session files (*.h5)")
        if path:
            self.sync_path.setText(path)

    def estimate_offset(self, path: str):
        path = (path or "").strip()
        if not path:
            self.window.show_error("Time offset", "Choose a session file first.")
            return None
        write = self.sync_write.isChecked()
        try:
            job = SyncJob(path, write=write, out=self.sync_out.text().strip() or None)
        except CalibrationError as e:
            self.window.show_error("Time offset", first_line(e))
            return None
        self.sync_button.setEnabled(False)
        self.sync_label.setText("estimating \u2026")

        def work(task):
            return run_time_sync(job)

        def finished(outcome):
            self.sync_result = outcome.result
            self.sync_button.setEnabled(True)
            text = _describe_sync(outcome.result, write)
            if job.out:
                text += f", saved in {Path(job.out).name}"
            self.sync_label.setText(text)

        def failed(msg):
            self.sync_button.setEnabled(True)
            self.sync_label.setText(f"no estimate: {msg}")
            self.window.show_error("Time offset", f"{Path(path).name}: {msg}")

        return run_in_background(work, finished, failed, name="time-sync")

    # ---- extrinsics --------------------------------------------------------------------------------
    def extrinsics_job(self):
        """The ExtrinsicsJob of the controls (None + a message when they do not make one)."""
        text = self.ext_input.text().strip()
        if text and text == self.window.hub.camera_spec:
            self.window.show_error("Extrinsics", "Disconnect the camera first: the calibration "
                                                 "opens it itself.")
            return None
        try:
            # an OAK opened here gets the devices panel's OAK settings, as when it streams
            settings = dict(self.window.hub.camera_settings) if is_oak_spec(text) else {}
            return ExtrinsicsJob.for_input(
                text, camera_settings=settings,
                intrinsics=self.ext_intrinsics.text().strip() or None,
                board=self.ext_board.text().strip() or DEFAULT_BOARD,
                method=self.ext_method.currentText(), out=self.ext_out.text().strip() or None,
                write=self.ext_write.text().strip() or None)
        except CalibrationError as e:
            self.window.show_error("Extrinsics", first_line(e))
            return None

    def estimate_extrinsics(self):
        job = self.extrinsics_job()
        if job is None:
            return None
        self.ext_button.setEnabled(False)
        self.ext_label.setText("estimating \u2026")

        def finished(ext):
            self.extrinsics_result = ext
            self.ext_button.setEnabled(True)
            parts = [f"by {ext.method}"] + [f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                            for k, v in ext.residual.items()]
            if job.out:
                parts.append(f"saved in {Path(job.out).name}")
            if job.write:
                parts.append(f"stored in {Path(job.write).name}")
            self.ext_label.setText(", ".join(parts))

        def failed(msg):
            self.ext_button.setEnabled(True)
            self.ext_label.setText(f"no extrinsics: {msg}")
            self.window.show_error("Extrinsics", msg)

        return run_in_background(lambda task: run_extrinsics(job), finished, failed,
                                 name="extrinsics")


def _describe_sync(res, written: bool) -> str:
    off = getattr(res, "offset_s", None)
    drift = getattr(res, "drift_ppm", None)
    parts = []
    if off is not None:
        parts.append(f"offset {off * 1e3:+.1f} ms (added to glove times)")
    if drift:
        parts.append(f"drift {drift:+.1f} ppm")
    for name in ("score", "n_events"):
        v = getattr(res, name, None)
        if v is not None:
            parts.append(f"{name.replace('_', ' ')} {v:.3g}" if isinstance(v, float) else f"{name.replace('_', ' ')} {v}")
    if written:
        parts.append("written into the session")
    return ", ".join(parts) if parts else str(res)
