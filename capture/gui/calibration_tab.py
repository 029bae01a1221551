"""Calibration tab: tare (with a progress bar), dead-taxel view, load/save a calibration file,
and the glove <-> camera time-offset estimate from a session.

All maths is the calib package's (``calib.tare``, ``calib.time_sync``); this tab collects the
frames, runs those functions in background tasks and shows the results. The calibration in use
is the app's (``MainWindow.calibration``): the views draw with it and new recordings snapshot it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from drivers.glove_spec import COLS, ROWS

from drivers.errors import first_line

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
        self.sync_result = None
        from drivers.glove_layout import default_layout

        self.layout_ = default_layout()

        # ---- tare -----------------------------------------------------------------------------
        tare_box = QtWidgets.QGroupBox("Tare (glove at rest, unloaded)")
        self.tare_seconds = QtWidgets.QDoubleSpinBox()
        self.tare_seconds.setRange(0.5, 60.0)
        self.tare_seconds.setValue(3.0)
        self.tare_seconds.setSuffix(" s")
        self.tare_button = QtWidgets.QPushButton("Tare now")
        self.tare_button.clicked.connect(self.start_tare)
        self.tare_progress = QtWidgets.QProgressBar()
        self.tare_progress.setRange(0, 100)
        self.tare_progress.setValue(0)
        self.tare_label = QtWidgets.QLabel("Keep the hand still and unloaded while the tare runs.")
        self.tare_label.setWordWrap(True)
        tl = QtWidgets.QGridLayout(tare_box)
        tl.addWidget(QtWidgets.QLabel("Duration"), 0, 0)
        tl.addWidget(self.tare_seconds, 0, 1)
        tl.addWidget(self.tare_button, 0, 2)
        tl.addWidget(self.tare_progress, 1, 0, 1, 3)
        tl.addWidget(self.tare_label, 2, 0, 1, 3)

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
        self.sync_label = QtWidgets.QLabel("")
        self.sync_label.setWordWrap(True)
        sl = QtWidgets.QGridLayout(sync_box)
        sl.addWidget(self.sync_path, 0, 0)
        sl.addWidget(browse, 0, 1)
        sl.addWidget(self.sync_button, 0, 2)
        sl.addWidget(self.sync_write, 1, 0, 1, 3)
        sl.addWidget(self.sync_label, 2, 0, 1, 3)

        left = QtWidgets.QVBoxLayout()
        left.addWidget(tare_box)
        left.addWidget(file_box)
        left.addWidget(sync_box)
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
        lw.setMaximumWidth(520)
        lay.addWidget(lw)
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
    def start_tare(self):
        glove = self.window.hub.glove
        if glove is None:
            self.window.show_error("Tare", "Connect the glove first (Devices panel).")
            return None
        if self.window.recording.is_recording:
            self.window.show_error("Tare", "Stop the recording before taring.")
            return None
        seconds = float(self.tare_seconds.value())
        base = self.window.calibration
        self.tare_button.setEnabled(False)
        self.tare_progress.setValue(0)
        self.tare_label.setText("taring \u2026 keep the hand still")

        def work(task):
            from calib.tare import compute_tare, record_frames

            glove.read_available()   # only frames from now on
            chunks, step, done = [], 0.25, 0.0
            while done < seconds - 1e-9:
                if task.cancelled:
                    raise RuntimeError("tare cancelled")
                dt = min(step, seconds - done)
                chunks.append(record_frames(glove, dt))
                done += dt
                task.report(done / seconds)
            frames = np.concatenate(chunks)
            res = compute_tare(frames, self.layout_)
            return res, res.apply(base)

        def finished(out):
            res, calib = out
            self.tare_result = res
            self.tare_button.setEnabled(True)
            self.tare_progress.setValue(100)
            self.tare_label.setText(res.summary())
            self._apply(calib, res.reasons)

        def failed(msg):
            self.tare_button.setEnabled(True)
            self.tare_progress.setValue(0)
            self.tare_label.setText(f"tare failed: {msg}")
            self.window.show_error("Tare", msg)

        return run_in_background(work, finished, failed,
                                 lambda f: self.tare_progress.setValue(int(round(100 * f))),
                                 name="tare")

    # ---- files -----------------------------------------------------------------------------------
    def load_calibration(self, path: str) -> bool:
        from drivers.glove_convert import GloveCalibration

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

    def _save_dialog(self) -> None:
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Save the calibration", "calibration.json",
                                                        "Calibration (*.json)")
        if path:
            try:
                self.window.calibration.save(path)
            except Exception as e:
                self.window.show_error("Calibration", f"Cannot save {path}:\n{e}")

    def reset_calibration(self) -> None:
        from drivers.glove_convert import default_calibration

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
        self.sync_button.setEnabled(False)
        self.sync_label.setText("estimating \u2026")

        def work(task):
            from calib import time_sync

            fn = getattr(time_sync, "sync_session", None)
            if fn is None:
                raise RuntimeError("this version of calib.time_sync has no session-level "
                                   "estimate (sync_session)")
            return fn(Path(path), write=write)

        def finished(res):
            self.sync_result = res
            self.sync_button.setEnabled(True)
            self.sync_label.setText(_describe_sync(res, write))

        def failed(msg):
            self.sync_button.setEnabled(True)
            self.sync_label.setText(f"no estimate: {msg}")
            self.window.show_error("Time offset", f"{Path(path).name}: {msg}")

        return run_in_background(work, finished, failed, name="time-sync")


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
