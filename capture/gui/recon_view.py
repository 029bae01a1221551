"""The Reconstruction tab: a session's reconstruction frame by frame, batch runs, near-live.

- **View**: the input cloud, object mesh and hand (after refinement, before, both overlaid, or
  side by side), the taxels on the hand coloured by force with contacts highlighted
  (``recon_scene``); a timeline to scrub and to play at the recording's rate; per-frame plots of
  the refinement's energies, contact pairs and the hand's change from the refinement; the
  frame's metrics when the session has ground truth.
- **Batch**: ``run_batch(paths)`` reconstructs sessions in a child process
  (``recon_jobs.batch_main`` through ``recon_worker.ProcessJob``) with a progress bar, cancel
  (clean, after the current frame), resume and redo (from the start, replacing the result,
  after a confirmation), into the output folder chosen in the tab (default: beside each
  session); the frames appear in the view as they are written (the result file is SWMR).
- **Near-live**: while the app records and near-live is on, a niced child follows the live file
  and the view shows its newest reconstructed frame with how far behind live it is.

The reconstruction itself is ``recon.reconstruct``; this module only wires and draws.
"""
from __future__ import annotations

import os
import time
from collections import deque
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from .recon_data import HAND_MODES, ResultData
from .recon_scene import Scene, SceneView
from .recon_worker import ProcessJob, start_server, stop_server_start
from .workers import run_in_background

SPEEDS = (0.25, 0.5, 1.0, 2.0)
ENERGY_KEYS = ("E", "B", "L_r", "L_o", "total")
ENERGY_PENS = {"E": (250, 170, 60), "B": (120, 200, 255), "L_r": (180, 120, 255),
               "L_o": (120, 220, 140), "total": (235, 235, 240)}
NEARLIVE_THREADS = 1
"""Torch threads of the near-live child: one core for it, the other for recorder and app."""
LATENCY_WINDOW = 300
TURN_CHOICES = ((1, "1 reading (fast)"), (2, "2 readings"), (4, "4 readings (most accurate)"))
"""The network's test-time turns a run started here may use (``ReconstructConfig.turns``;
docs/network.md, "Test-time turns": 4 costs about 3.5x the network's time). Near-live always
reads once: it has to keep up with the recording."""
_TAB_FOLDER = object()
"""``run_batch``'s default output folder: the one chosen in the tab."""
UI_REMEDY = {"replace": "Redo replaces it",
             "redo": "Redo reconstructs it again",
             "redo_or_elsewhere": "Redo reconstructs it again with these settings, or choose "
                                  "another output folder",
             "resume_or_restart": "Resume continues it, Redo starts again",
             "restart": "Redo starts again",
             "resume": "Resume continues"}
"""The pipeline's remedies (``recon.reconstruct.REMEDIES``) in the tab's words: its buttons,
not the command line's flags."""


RESUME_REMEDIES = ("resume", "resume_or_restart")
"""The pipeline's remedies that Resume carries out."""


def resumable(result: dict | None) -> bool:
    """Whether Resume continues a session of the last run (its ``batch_results`` entry, None:
    not run): the pipeline says so (cancelled, a partial result left by another run, the disk
    ran short), or it did not finish without saying why (not run, the worker stopped)."""
    r = result or {}
    if r.get("remedy"):
        return r["remedy"] in RESUME_REMEDIES
    return r.get("status") not in ("done", "up-to-date", "skipped")


def ui_reason(summary: dict) -> str:
    """A session summary's reason and remedy (``ReconstructSummary`` fields) in the tab's words."""
    from recon.reconstruct.pipeline import advice

    return advice(summary.get("reason", ""), summary.get("remedy", ""), UI_REMEDY)


_WARM = {"task": None}


def warm_up() -> None:
    """Import the reconstruction modules (torch among them) in a background thread once, so
    that no later call on the GUI thread pays for it (the tab started the fork server)."""
    if _WARM["task"] is None:
        def work(task):
            import importlib

            for name in ("sessions.reconstruction", "recon.reconstruct.frames", "recon.metrics"):
                importlib.import_module(name)
            from recon.reconstruct import ReconstructConfig

            ReconstructConfig()              # its validation imports the optimiser
        _WARM["task"] = run_in_background(work, name="recon-warm-up")


def _fmt(v: float, unit: str = "", nd: int = 1) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.{nd}f}{unit}"


class ReconView(QtWidgets.QWidget):
    """Signals: ``error(title, text)`` (the main window shows a message box),
    ``batch_finished(summaries)``."""

    error = QtCore.Signal(str, str)
    batch_finished = QtCore.Signal(list)

    def __init__(self, use_gl: bool | None = None, parent=None) -> None:
        super().__init__(parent)
        self.data: ResultData | None = None
        self.index = 0
        self.mode = "refined"
        self.model_path: str | None = None       # None: the shipped checkpoint
        self.config_overrides: dict = {}          # ReconstructConfig fields for new runs
        self.batch: ProcessJob | None = None
        self.batch_sessions: list[str] = []
        self.batch_results: dict[int, dict] = {}
        self.batch_current: int | None = None
        self.batch_out: str | None = None         # the run's output folder (None: beside)
        self.batch_cancelled = False              # the run's farewell said it was cancelled
        self._replacing: dict[str, int] = {}      # result path -> inode it had before a redo
        self.nearlive: ProcessJob | None = None
        self.nearlive_frames = 0
        self.nearlive_skipped = 0
        self.nearlive_latency_s: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self.nearlive_times: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self.nearlive_last: dict | None = None
        self._pending_live: dict | None = None
        self._live_force_max = 0.0      # colour scale of near-live: the largest force seen
        self.nearlive_info: dict = {}
        self.nearlive_config: dict = {}           # ReconstructConfig fields of the near-live run
        self._hand_faces_live: np.ndarray | None = None
        self._table: dict | None = None
        self._playing = False
        self._play_wall = 0.0
        self._play_pos = 0.0

        # ---- top bar --------------------------------------------------------------------------
        self.title = QtWidgets.QLabel("No reconstruction open: pick a session in the Sessions "
                                      "tab (Reconstruct / Open reconstruction) or open a file.")
        self.title.setWordWrap(True)
        self.note_label = QtWidgets.QLabel("")
        self.note_label.setWordWrap(True)
        self.note_label.setVisible(False)
        self.note_label.setStyleSheet("background:#5b3a12; color:#ffe4b5; padding:3px 8px; "
                                      "border-radius:4px")
        self.open_button = QtWidgets.QPushButton("Open\u2026")
        self.open_button.setToolTip("Open a session (.h5) or its reconstruction (.recon.h5)")
        self.open_button.clicked.connect(self._open_dialog)
        self.mode_box = QtWidgets.QComboBox()
        for m in HAND_MODES:
            self.mode_box.addItem({"refined": "hand: after refinement",
                                   "before": "hand: before refinement (network)",
                                   "both": "hand: both (before translucent)",
                                   "side by side": "hand: before | after"}[m], m)
        self.mode_box.currentIndexChanged.connect(lambda i: self.set_mode(self.mode_box.itemData(i)))
        self.points_check = QtWidgets.QCheckBox("points")
        self.points_check.setChecked(True)
        self.points_check.toggled.connect(self._layers_changed)
        self.object_check = QtWidgets.QCheckBox("object")
        self.object_check.setChecked(True)
        self.object_check.toggled.connect(self._layers_changed)
        self.taxels_check = QtWidgets.QCheckBox("taxels")
        self.taxels_check.setChecked(True)
        self.taxels_check.setToolTip("taxels on the hand coloured by force (inferno, 0 .. the "
                                     "session's largest force), contacts magenta and larger")
        self.taxels_check.toggled.connect(self._layers_changed)
        top = QtWidgets.QHBoxLayout()
        top.addWidget(self.title, 1)
        top.addWidget(self.mode_box)
        top.addWidget(self.points_check)
        top.addWidget(self.object_check)
        top.addWidget(self.taxels_check)
        top.addWidget(self.open_button)

        # ---- 3-D views ----------------------------------------------------------------------------
        self.view_after = SceneView("", use_gl=use_gl)
        self.view_before = SceneView("before refinement", use_gl=use_gl)
        self.view_before.setVisible(False)
        self.use_gl = self.view_after.use_gl
        scenes = QtWidgets.QWidget()
        sl = QtWidgets.QHBoxLayout(scenes)
        sl.setContentsMargins(0, 0, 0, 0)
        sl.addWidget(self.view_before, 1)
        sl.addWidget(self.view_after, 1)

        # ---- plots and metrics -------------------------------------------------------------------
        self.plots = pg.GraphicsLayoutWidget()
        self.energy_plot = self.plots.addPlot(row=0, col=0, title="refinement energies")
        self.energy_plot.addLegend(offset=(-4, 4), labelTextSize="7pt")
        self.energy_curves = {k: self.energy_plot.plot([], [], pen=pg.mkPen(ENERGY_PENS[k], width=1.2),
                                                       name=k, connect="finite")
                              for k in ENERGY_KEYS}
        self.pairs_plot = self.plots.addPlot(row=1, col=0, title="contact pairs")
        self.pairs_curve = self.pairs_plot.plot([], [], pen=pg.mkPen((255, 120, 200), width=1.2),
                                                connect="finite")
        self.change_plot = self.plots.addPlot(row=2, col=0, title="hand change (mm)")
        self.change_curve = self.change_plot.plot([], [], pen=pg.mkPen((240, 190, 150), width=1.2),
                                                  connect="finite")
        self.cursors = []
        for p in (self.energy_plot, self.pairs_plot, self.change_plot):
            p.showGrid(x=True, y=True, alpha=0.2)
            p.getAxis("bottom").enableAutoSIPrefix(False)
            line = pg.InfiniteLine(0, angle=90, pen=pg.mkPen((250, 250, 120), width=1))
            p.addItem(line)
            self.cursors.append(line)
        self.pairs_plot.setXLink(self.energy_plot)
        self.change_plot.setXLink(self.energy_plot)
        self.change_plot.setLabel("bottom", "frame")
        self.plots.setMinimumWidth(340)
        self.change_plot.setToolTip("mean shift of the 21 joints from the network's hand to the "
                                    "refined one, mm")
        self.frame_info = QtWidgets.QLabel("")
        self.frame_info.setTextFormat(QtCore.Qt.TextFormat.RichText)
        self.frame_info.setWordWrap(True)
        self.frame_info.setAlignment(QtCore.Qt.AlignmentFlag.AlignTop)
        right = QtWidgets.QWidget()
        rl = QtWidgets.QVBoxLayout(right)
        rl.setContentsMargins(0, 0, 0, 0)
        rl.addWidget(self.plots, 3)
        rl.addWidget(self.frame_info, 1)
        split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        split.addWidget(scenes)
        split.addWidget(right)
        split.setStretchFactor(0, 3)
        split.setStretchFactor(1, 1)
        split.setSizes([600, 420])

        # ---- timeline -----------------------------------------------------------------------------
        self.play_button = QtWidgets.QPushButton("\u25b6 Play")
        self.play_button.setCheckable(True)
        self.play_button.toggled.connect(self._play_toggled)
        self.prev_button = QtWidgets.QToolButton(text="\u25c0|")
        self.prev_button.clicked.connect(lambda: self.seek(self.index - 1))
        self.next_button = QtWidgets.QToolButton(text="|\u25b6")
        self.next_button.clicked.connect(lambda: self.seek(self.index + 1))
        self.slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
        self.slider.setRange(0, 0)
        self.slider.valueChanged.connect(self._slider_moved)
        self.speed_box = QtWidgets.QComboBox()
        for s in SPEEDS:
            self.speed_box.addItem(f"{s:g}x", s)
        self.speed_box.setCurrentIndex(SPEEDS.index(1.0))
        self.frame_label = QtWidgets.QLabel("frame - / -")
        self.frame_label.setMinimumWidth(230)
        timeline = QtWidgets.QHBoxLayout()
        for w in (self.prev_button, self.play_button, self.next_button):
            timeline.addWidget(w)
        timeline.addWidget(self.slider, 1)
        timeline.addWidget(QtWidgets.QLabel("speed"))
        timeline.addWidget(self.speed_box)
        timeline.addWidget(self.frame_label)
        self.play_timer = QtCore.QTimer(self)
        self.play_timer.setInterval(33)
        self.play_timer.timeout.connect(self._play_tick)

        # ---- batch and near-live -----------------------------------------------------------------
        self.progress = QtWidgets.QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setValue(0)
        self.progress.setFormat("no reconstruction running")
        self.progress.setTextVisible(True)
        self.cancel_button = QtWidgets.QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel_batch)
        self.resume_button = QtWidgets.QPushButton("Resume")
        self.resume_button.setEnabled(False)
        self.resume_button.setToolTip("Continue the cancelled or interrupted run where it stopped")
        self.resume_button.clicked.connect(self.resume_batch)
        self.redo_button = QtWidgets.QPushButton("Redo\u2026")
        self.redo_button.setEnabled(False)
        self.redo_button.setToolTip("Reconstruct again from the first frame, replacing the "
                                    "existing result (asks first)")
        self.redo_button.clicked.connect(lambda: self.redo())
        self.redo_box: QtWidgets.QMessageBox | None = None
        self.out_edit = QtWidgets.QLineEdit()
        self.out_edit.setPlaceholderText("beside the session")
        self.out_edit.setToolTip("Folder of the results (S.recon.h5) of runs started here; "
                                 "empty: beside each session")
        self.out_edit.textChanged.connect(lambda _: self._update_controls())
        out_browse = QtWidgets.QToolButton(text="\u2026")
        out_browse.setToolTip("Choose the output folder")
        out_browse.clicked.connect(self._out_dialog)
        self.batch_status = QtWidgets.QLabel("")
        self.batch_status.setTextFormat(QtCore.Qt.TextFormat.RichText)
        self.nearlive_check = QtWidgets.QCheckBox("near-live while recording")
        self.nearlive_check.setToolTip("Reconstruct the newest recorded frames in a background "
                                       "process (lower OS priority) while the app records")
        self.latency_label = QtWidgets.QLabel("near-live off")
        self.latency_label.setTextFormat(QtCore.Qt.TextFormat.RichText)
        runs = QtWidgets.QHBoxLayout()
        runs.addWidget(self.progress, 2)
        runs.addWidget(self.cancel_button)
        runs.addWidget(self.resume_button)
        runs.addWidget(self.redo_button)
        runs.addWidget(self.batch_status, 1)
        runs.addSpacing(16)
        runs.addWidget(self.nearlive_check)
        runs.addWidget(self.latency_label, 1)

        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(4, 4, 4, 4)
        lay.addLayout(top)
        lay.addWidget(self.note_label)
        lay.addWidget(split, 1)
        lay.addLayout(timeline)
        lay.addLayout(runs)
        self.turns_box = QtWidgets.QComboBox()
        for n, label in TURN_CHOICES:
            self.turns_box.addItem(label, n)
        self.turns_box.setToolTip("How often the network reads each frame (turned about the "
                                  "vertical, then averaged): more readings are more accurate "
                                  "and take about as many times longer. Near-live reads once.")
        outs = QtWidgets.QHBoxLayout()
        outs.addWidget(QtWidgets.QLabel("Results of runs started here go to"))
        outs.addWidget(self.out_edit, 1)
        outs.addWidget(out_browse)
        outs.addSpacing(16)
        outs.addWidget(QtWidgets.QLabel("Network:"))
        outs.addWidget(self.turns_box)
        lay.addLayout(outs)
        self._update_controls()
        # The first job's start() would wait for the fork server's preload (torch, ~2 s) on
        # the GUI thread: start the server now, in the background.
        start_server()

    @property
    def note(self) -> str:
        return self.note_label.text()

    @note.setter
    def note(self, text: str) -> None:
        """A banner above the view (e.g. the demo's untrained network); empty hides it."""
        self.note_label.setText(text or "")
        self.note_label.setVisible(bool(text))

    # ---- opening -------------------------------------------------------------------------------
    def _open_dialog(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self, "Open a session or its reconstruction", "", "HDF5 (*.h5 *.hdf5);;All files (*)")
        if path:
            self.open(path)

    def open(self, path: str | Path, on_done=None):
        """Open a session's reconstruction (a session file or a ``.recon.h5``) in the
        background; errors become a message (``error``)."""
        out = self.output_folder()

        def work(task):
            return ResultData.open(path, out)      # a session's result: the output folder first

        def done(data: ResultData) -> None:
            self.set_data(data)
            if on_done is not None:
                on_done(data)

        def failed(msg: str) -> None:
            self.error.emit("Reconstruction", f"Cannot open the reconstruction of {path}:\n{msg}")

        return run_in_background(work, done, failed, name="open-reconstruction")

    def set_data(self, data: ResultData | None) -> None:
        self.close_data()
        self.data = data
        self.view_after.reset_bounds()
        self.view_before.reset_bounds()
        self.index = 0
        if data is None:
            return
        self._reload_table()
        self.slider.blockSignals(True)
        self.slider.setRange(0, max(data.frames - 1, 0))
        self.slider.setValue(0)
        self.slider.blockSignals(False)
        self._update_title()
        if data.frames:
            self.show_index(0)
        self._update_controls()

    def close_data(self) -> None:
        self._set_playing(False)
        if self.data is not None:
            self.data.close()
        self.data = None
        self._table = None

    def _update_title(self) -> None:
        d = self.data
        if d is None:
            return
        import html

        from recon.reconstruct.config import refine_ran

        model = d.recon.model or {}
        mname = Path(str(model.get("path") or model.get("checkpoint") or "shipped")).name
        frame = d.recon.frame
        summ = d.recon.summary or {}
        # the mode that ran (a session without a glove runs "fixed" whatever was asked), and
        # the run's own warnings (no glove, no extrinsics, unpaired frames)
        mode = refine_ran(d.recon)
        warns = [str(w) for w in (summ.get("warnings") or [])]
        text = (f"<b>{d.session_path.name}</b> \u2192 {d.result_path.name} &nbsp; "
                f"{d.frames} frame(s), {d.status}; refine <i>{mode}</i>, model {mname}; "
                f"lengths in the {frame} frame, drawn from the camera")
        if warns:
            more = f" (and {len(warns) - 1} more: hover)" if len(warns) > 1 else ""
            text += (f"<br><span style='color:#e0a040'>\u26a0 {html.escape(warns[0])}{more}</span>")
        self.title.setText(text)
        self.title.setToolTip("\n".join(warns))

    # ---- drawing -------------------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        if mode not in HAND_MODES:
            raise ValueError(f"hand mode must be one of {', '.join(HAND_MODES)}")
        self.mode = mode
        i = self.mode_box.findData(mode)
        if i != self.mode_box.currentIndex():
            self.mode_box.blockSignals(True)
            self.mode_box.setCurrentIndex(i)
            self.mode_box.blockSignals(False)
        side = mode == "side by side"
        self.view_before.setVisible(side)
        self.view_after.title.setText("after refinement" if side else "")
        if self.data is not None and self.data.frames:
            self.show_index(self.index)
        elif self.nearlive_last is not None:
            self._show_nearlive(self.nearlive_last)

    def _layers_changed(self) -> None:
        for v in (self.view_after, self.view_before):
            v.show_points = self.points_check.isChecked()
            v.show_taxels = self.taxels_check.isChecked()
            v.show_object = self.object_check.isChecked()
            v.redraw()

    def show_index(self, i: int) -> None:
        """Draw result frame i (clamped) and move the timeline and plot cursors there."""
        d = self.data
        if d is None or not d.frames:
            return
        i = int(min(max(i, 0), d.frames - 1))
        self.index = i
        scenes = d.scene(i, self.mode)
        if len(scenes) == 2:
            self.view_before.show_scene(scenes[0])
            self.view_after.show_scene(scenes[1])
        else:
            self.view_after.show_scene(scenes[0])
        if self.slider.value() != i:
            self.slider.blockSignals(True)
            self.slider.setValue(i)
            self.slider.blockSignals(False)
        for c in self.cursors:
            c.setValue(i + 1)              # the plots count frames from 1, as the labels
        ts = d.recon.timestamps
        self.frame_label.setText(f"frame {i + 1} / {d.frames}  camera #{d.camera_index(i)}  "
                                 f"t {ts[i]:.2f} s")
        self._show_frame_info(i)

    def _show_frame_info(self, i: int) -> None:
        d = self.data
        diag = d.recon.diagnostics(i)
        e = diag["energies"]
        contact = d.recon.contact(i)
        forces = d.recon.forces(i)
        rows = [f"<b>frame {i + 1}</b> (camera #{d.camera_index(i)}, glove "
                f"#{int(d.recon.glove_index[i])}, skew {_fmt(float(d.recon.skew_ms[i]), ' ms')})",
                "energies: " + ", ".join(f"{k} {_fmt(e[k], nd=4)}" for k in ENERGY_KEYS),
                f"contact pairs {diag['pairs']}, {int(contact.sum())} taxels in contact"
                + ("" if forces is None else
                   f", total force {float(np.nansum(forces)):.3g} (HOT units; colour "
                   f"scale 0..{d.force_max:.3g})"),
                f"network {_fmt(diag['net_ms'], ' ms', 0)}, refinement "
                f"{_fmt(diag['refine_ms'], ' ms', 0)} ({diag['iterations']} iterations)"]
        if self._table is not None and i < len(self._table["hand_change_mm"]):
            rows.append(f"hand change by refinement {_fmt(self._table['hand_change_mm'][i], ' mm')}")
        m = d.metrics(i) if d.has_ground_truth else None
        if m is not None:
            rows.append(f"<span style='color:#a7f3d0'>ground truth: MPJPE before "
                        f"{_fmt(m['mpjpe_before_mm'], ' mm')}, after {_fmt(m['mpjpe_after_mm'], ' mm')}"
                        f"</span>")
        elif d.has_ground_truth:
            rows.append("<span style='color:#9aa0aa'>ground truth without hand joints: no metrics</span>")
        self.metrics_now = m
        self.frame_info.setText("<br>".join(rows))

    def _reload_table(self) -> None:
        d = self.data
        if d is None:
            return
        t = d.table()
        self._table = t
        # result frame numbers from 1, as the timeline's and the frame info's "frame N"
        x = np.arange(1, len(t["hand_change_mm"]) + 1, dtype=float)
        for k, c in self.energy_curves.items():
            y = np.asarray(t.get(k, np.full(len(x), np.nan)), float)[: len(x)]
            c.setData(x, y)
        self.pairs_curve.setData(x, np.asarray(t["pairs"], float)[: len(x)])
        self.change_curve.setData(x, t["hand_change_mm"])
        # The x range is set, not auto-ranged: the linked plots and cursor lines keep pyqtgraph's
        # auto-range at its first (empty) extent.
        self.energy_plot.setXRange(1, max(len(x), 2), padding=0.02)
        for p in (self.energy_plot, self.pairs_plot, self.change_plot):
            p.enableAutoRange(axis="y")

    def refresh_data(self) -> None:
        """Pick up frames a running reconstruction wrote (SWMR)."""
        d = self.data
        if d is None:
            return
        before = d.frames
        try:
            n = d.refresh()
        except Exception as e:    # a file being replaced or left by a killed writer
            from drivers.errors import first_line

            self.batch_status.setText(f"<span style='color:#fca5a5'>cannot read "
                                      f"{d.result_path.name} now: {first_line(e)}</span>")
            return
        if n != before:
            self.slider.setRange(0, max(n - 1, 0))
            self._reload_table()
            if before == 0:
                self.show_index(0)
        self._update_title()
        self._update_controls()

    # ---- timeline ------------------------------------------------------------------------------
    def _slider_moved(self, v: int) -> None:
        self.show_index(v)
        if self._playing:
            self._play_pos = self._time_of(v)
            self._play_wall = time.monotonic()

    def seek(self, i: int) -> None:
        """Move the timeline to frame i (as the slider would)."""
        self.slider.setValue(int(i))

    def _time_of(self, i: int) -> float:
        ts = self.data.recon.timestamps if self.data is not None else np.zeros(0)
        return float(ts[min(max(i, 0), len(ts) - 1)]) if len(ts) else 0.0

    def _play_toggled(self, on: bool) -> None:
        self._set_playing(on)

    def _set_playing(self, on: bool) -> None:
        on = bool(on) and self.data is not None and self.data.frames > 1
        self._playing = on
        if on:
            if self.index >= self.data.frames - 1:
                self.show_index(0)
            self._play_pos = self._time_of(self.index)
            self._play_wall = time.monotonic()
            self.play_timer.start()
        else:
            self.play_timer.stop()
        if self.play_button.isChecked() != on:
            self.play_button.blockSignals(True)
            self.play_button.setChecked(on)
            self.play_button.blockSignals(False)
        self.play_button.setText("|| Pause" if on else "\u25b6 Play")

    def _play_tick(self) -> None:
        """Advance at the recording's rate (frame times from the result) times the speed."""
        d = self.data
        if d is None or not d.frames:
            self._set_playing(False)
            return
        speed = float(self.speed_box.currentData() or 1.0)
        pos = self._play_pos + (time.monotonic() - self._play_wall) * speed
        ts = d.recon.timestamps
        i = int(np.searchsorted(ts, pos, side="right")) - 1
        i = min(max(i, 0), d.frames - 1)
        if i != self.index:
            self.slider.blockSignals(True)
            self.show_index(i)
            self.slider.blockSignals(False)
        if pos >= ts[-1]:
            self._set_playing(False)

    # ---- batch ---------------------------------------------------------------------------------
    def run_config(self, **extra) -> dict:
        """The ReconstructConfig fields (a plain dict) of runs started here. Validated by the
        child process (``ReconstructConfig.from_dict``): building the config imports torch,
        which the GUI thread never waits for."""
        kw = {"turns": int(self.turns_box.currentData()), **self.config_overrides}
        if self.model_path:
            kw["model"] = str(self.model_path)
        kw.update(extra)
        return kw

    def showEvent(self, event) -> None:
        super().showEvent(event)
        warm_up()

    def output_folder(self) -> str | None:
        """The folder chosen for the results of runs started here (absolute); None: beside
        each session."""
        text = self.out_edit.text().strip()
        return str(Path(text).expanduser().absolute()) if text else None

    def _out_dialog(self) -> None:
        path = QtWidgets.QFileDialog.getExistingDirectory(self, "Output folder of the results",
                                                          self.out_edit.text().strip())
        if path:
            self.out_edit.setText(path)

    def run_batch(self, sessions: list[str], resume: bool = False, force: bool = False,
                  out_dir=_TAB_FOLDER):
        """Reconstruct ``sessions`` in a child process into ``out_dir`` (None: beside each
        session; default: the tab's output folder); ``force`` replaces existing results.
        Returns the ProcessJob (None when a run is already going or the settings are bad: a
        message says why)."""
        from .recon_jobs import batch_main

        if self.batch is not None and self.batch.running:
            self.error.emit("Reconstruction", "A reconstruction is already running: cancel it first.")
            return None
        sessions = [str(s) for s in sessions]
        if not sessions:
            self.error.emit("Reconstruction", "Select one or more sessions first.")
            return None
        if out_dir is _TAB_FOLDER:
            out_dir = self.output_folder()
        if out_dir is not None and Path(out_dir).exists() and not Path(out_dir).is_dir():
            self.error.emit("Reconstruction", f"The output folder {out_dir} is a file: choose "
                                              f"a folder (or leave it empty: beside the session).")
            return None
        cfg = self.run_config()
        warm_up()
        self.batch_sessions = sessions
        self.batch_results = {}
        self.batch_current = None
        self.batch_out = out_dir
        self.batch_cancelled = False
        if not force:
            self._replacing = {}
        job = ProcessJob(batch_main, (sessions, cfg),
                         {"resume": resume, "force": force, "out_dir": out_dir},
                         name="reconstruction", parent=self)
        job.message.connect(self._batch_message)
        job.ended.connect(lambda code: self._batch_ended(None))
        job.crashed.connect(self._batch_ended)
        self.batch = job
        self.progress.setValue(0)
        self.progress.setFormat(f"starting ({len(sessions)} session(s))\u2026")
        self.batch_status.setText("")
        job.start_when_ready()           # the GUI thread never waits for the server's preload
        self._update_controls()
        return job

    def cancel_batch(self) -> None:
        """Stop the run after the frame in progress (the result file stays resumable)."""
        if self.batch is not None and self.batch.running:
            self.batch.stop()
            self.progress.setFormat("cancelling after the current frame\u2026")
            self.cancel_button.setEnabled(False)

    def resume_batch(self):
        """Run again, continuing unfinished result files, for the sessions not done yet."""
        todo = [s for k, s in enumerate(self.batch_sessions)
                if resumable(self.batch_results.get(k))]
        return self.run_batch(todo or self.batch_sessions, resume=True, out_dir=self.batch_out)

    def redo_sessions(self) -> list[str]:
        """What Redo reconstructs again: the last run's sessions when the shown reconstruction
        is one of them (or none is shown), else the shown reconstruction's session."""
        d = self.data
        if d is not None and str(d.session_path) not in self.batch_sessions:
            return [str(d.session_path)]
        return list(self.batch_sessions)

    def redo(self, sessions: list[str] | None = None):
        """Reconstruct ``sessions`` (default: ``redo_sessions()``) again from the first frame
        into the output folder, replacing their results: asks first when a result exists
        (returns the question box, ``redo_box``; its Redo button starts the run), else starts
        at once (returns the ProcessJob). None when nothing can be redone (a message says
        why)."""
        from sessions.reconstruction import result_path

        if self.batch is not None and self.batch.running:
            self.error.emit("Reconstruction", "A reconstruction is already running: cancel it first.")
            return None
        sessions = [str(s) for s in (sessions if sessions is not None else self.redo_sessions())]
        if not sessions:
            self.error.emit("Reconstruction", "Open a reconstruction or select sessions first.")
            return None
        out = self.output_folder()
        existing = [result_path(s, out) for s in sessions]
        existing = [r for r in existing if r.exists()]
        if not existing:                      # nothing to replace: nothing to confirm
            return self._redo_confirmed(sessions, out)
        names = ", ".join(r.name for r in existing[:3]) + (f" and {len(existing) - 3} more"
                                                             if len(existing) > 3 else "")
        folders = {r.parent for r in existing}
        where = f"in {existing[0].parent}" if len(folders) == 1 else "beside the sessions"
        box = QtWidgets.QMessageBox(
            QtWidgets.QMessageBox.Icon.Question, "Redo the reconstruction",
            f"Reconstruct {len(sessions)} session(s) again from the first frame?\n\n"
            f"This replaces {names} {where}: the frames reconstructed so far are lost.",
            QtWidgets.QMessageBox.StandardButton.Cancel, self)
        go = box.addButton("Redo", QtWidgets.QMessageBox.ButtonRole.DestructiveRole)
        box.setDefaultButton(QtWidgets.QMessageBox.StandardButton.Cancel)
        box.setWindowModality(QtCore.Qt.WindowModality.WindowModal)
        box.buttonClicked.connect(lambda b: self._redo_confirmed(sessions, out) if b is go else None)
        box.open()                            # not exec(): the event loop (and the views) go on
        self.redo_box = box
        return box

    def _redo_confirmed(self, sessions: list[str], out: str | None):
        from sessions.reconstruction import result_path

        self.redo_box = None
        targets = {str(result_path(s, out)) for s in sessions}
        # The results being replaced: the view lets go of them and follows the new files only
        # once the run has put them in place (a different inode).
        self._replacing = {t: os.stat(t).st_ino for t in targets if os.path.exists(t)}
        if self.data is not None and str(self.data.result_path) in targets:
            self.close_data()
        return self.run_batch(sessions, force=True, out_dir=out)

    def _batch_message(self, kind: str, p: dict) -> None:
        n = max(len(self.batch_sessions), 1)
        if kind == "session":
            self.batch_current = p["index"]
            name = Path(p["session"]).name
            self.progress.setFormat(f"{name}: starting (session {p['index'] + 1}/{n})")
            self._follow(p["session"], p["out"])
        elif kind == "progress":
            k, done, total = p["index"], p["done"], max(p["total"], 1)
            self.progress.setValue(int(1000 * (k + done / total) / n))
            name = Path(self.batch_sessions[k]).name
            self.progress.setFormat(f"{name}: {done}/{total} frames (session {k + 1}/{n}) %p%")
            self.refresh_data()
        elif kind == "summary":
            self.batch_results[p["index"]] = p
            if p.get("status") in ("skipped", "failed"):
                self.error.emit("Reconstruction", f"{Path(p['session']).name} {p['status']}: "
                                                  f"{ui_reason(p)}")
            self.refresh_data()
        elif kind == "error":
            msg = p["message"]
            if p["index"] >= 0:
                self.batch_results[p["index"]] = {"status": "failed", "reason": msg}
                self.error.emit("Reconstruction", f"{Path(p['session']).name}: {msg}")
            else:                          # the run could not start (e.g. no model)
                for k in range(len(self.batch_sessions)):
                    self.batch_results[k] = {"status": "failed", "reason": msg}
                self.error.emit("Reconstruction", msg)
        elif kind == "finished":
            self.batch_cancelled = bool(p.get("cancelled"))

    def _follow(self, session: str, out: str) -> None:
        """Show the session being reconstructed as soon as its result file has its layout
        (frames then appear as they are written)."""
        d = self.data
        if d is not None and d.result_path == Path(out):
            return
        tries = {"n": 0}
        job = self.batch
        old_inode = self._replacing.get(str(Path(out)))

        def current() -> bool:
            return self.batch is job and job.running and self.batch_current is not None and \
                self.batch_sessions[self.batch_current] == session

        def opened(data) -> None:
            if data is not None and current():
                self.set_data(data)
            elif data is not None:
                data.close()
            elif current() and tries["n"] < 600:
                tries["n"] += 1
                QtCore.QTimer.singleShot(100, attempt)

        def work(task):
            # off the GUI thread: opening imports the pipeline's input stage (and torch)
            try:
                if not Path(out).exists() or os.stat(out).st_ino == old_inode:
                    return None     # not there yet, or still the result a redo replaces
                return ResultData(Path(session), Path(out))
            except Exception:       # the file is being created or replaced: try again
                return None

        def attempt() -> None:
            if current():
                run_in_background(work, opened, lambda msg: opened(None), name="follow-result")

        attempt()

    def _batch_ended(self, crash: str | None) -> None:
        results = [self.batch_results.get(k, {"status": "not run"}) for k in range(len(self.batch_sessions))]
        if crash:
            self.progress.setFormat("the worker stopped")
            self.batch_status.setText(f"<span style='color:#ef4444'>{crash}</span>")
            self.error.emit("Reconstruction", f"The reconstruction worker stopped: {crash}. "
                                              f"The app keeps running; Resume continues the run.")
        else:
            counts: dict[str, int] = {}
            for r in results:
                counts[r.get("status", "?")] = counts.get(r.get("status", "?"), 0) + 1
            text = ", ".join(f"{v} {k}" for k, v in counts.items())
            # cancelled before a session began (e.g. while the model loaded): all "not run"
            cancelled = bool(counts.get("cancelled")) or self.batch_cancelled
            self.progress.setFormat(("cancelled: " if cancelled else "finished: ") + text)
            if not cancelled:
                self.progress.setValue(1000)
            # why a result was left as it was (e.g. "already reconstructed; Redo ...")
            kept = [ui_reason(r) for r in results
                    if r.get("status") == "up-to-date" and (r.get("reason") or r.get("remedy"))]
            self.batch_status.setText(text + (f" ({kept[0]})" if kept else ""))
        self._replacing = {}
        self.refresh_data()
        self.batch_finished.emit(results)
        self._update_controls()

    # ---- near-live -------------------------------------------------------------------------------
    def nearlive_start(self, live_path: str | Path):
        """Follow the file being recorded (if near-live is switched on); returns the job."""
        from .recon_jobs import nearlive_main

        if not self.nearlive_check.isChecked():
            return None
        self.nearlive_stop()
        cfg = self.run_config(threads=NEARLIVE_THREADS, turns=1)
        self.nearlive_config = cfg
        self.nearlive_frames = self.nearlive_skipped = 0
        self.nearlive_latency_s.clear()
        self.nearlive_times.clear()
        self.nearlive_last = None
        self.nearlive_info = {}
        self._live_force_max = 0.0
        self.close_data()
        self.view_after.reset_bounds()
        self.view_before.reset_bounds()
        job = ProcessJob(nearlive_main, (str(live_path), cfg), name="near-live", parent=self)
        job.message.connect(self._nearlive_message)
        job.crashed.connect(lambda text: self._nearlive_ended(text))
        job.ended.connect(lambda code: self._nearlive_ended(None))
        self.nearlive = job
        self.latency_label.setText("near-live: starting\u2026")
        job.start_when_ready()
        self._update_controls()
        return job

    def nearlive_stop(self) -> None:
        if self.nearlive is not None and self.nearlive.running:
            self.nearlive.stop()

    def _nearlive_message(self, kind: str, p: dict) -> None:
        if kind == "ready":
            self._hand_faces_live = np.asarray(p["hand_faces"], np.int32)
            self.nearlive_info = {"pid": p["pid"], "nice": p["nice"], "frame": p["frame"]}
            self.latency_label.setText(f"near-live: waiting for frames (worker nice {p['nice']})")
        elif kind == "frame":
            self.nearlive_frames += 1
            self.nearlive_skipped = p["skipped"]
            self.nearlive_times.append(time.monotonic())
            # Draw only the newest of the frames that arrived together (the GUI never queues
            # drawing work behind the worker).
            first = self._pending_live is None
            self._pending_live = p
            if first:
                QtCore.QTimer.singleShot(0, self._draw_pending_live)
        elif kind == "error":
            self.error.emit("Near-live", p["message"])

    def _draw_pending_live(self) -> None:
        p, self._pending_live = self._pending_live, None
        if p is None:
            return
        self.nearlive_last = p
        if self.data is None:             # a reconstruction the user opened takes precedence
            self._show_nearlive(p)

    def _show_nearlive(self, p: dict) -> None:
        f = self._hand_faces_live
        meshes = {}
        if len(p["object_vertices"]) and len(p["object_faces"]):
            meshes["object"] = (p["object_vertices"], p["object_faces"])
        if f is not None and "hand_vertices" in p:
            if self.mode == "before" and "hand_before_vertices" in p:
                meshes["hand_net"] = (p["hand_before_vertices"], f)
            else:
                meshes["hand"] = (p["hand_vertices"], f)
                if self.mode == "both" and "hand_before_vertices" in p:
                    meshes["hand_before"] = (p["hand_before_vertices"], f)
        if p.get("forces") is not None and len(p["forces"]):
            m = float(np.nanmax(p["forces"]))
            if np.isfinite(m):
                self._live_force_max = max(self._live_force_max, m)
        scene = Scene(points=p["points"], meshes=meshes, taxels=p.get("taxels"),
                      forces=p.get("forces"), contact=p.get("contact"),
                      key=("live", p["camera_index"]), force_max=self._live_force_max or 1.0)
        self.view_after.show_scene(scene)
        latency = (time.monotonic_ns() - p["t_frame_ns"]) / 1e9   # shown now, captured then
        self.nearlive_latency_s.append(latency)
        lat = np.asarray(self.nearlive_latency_s)
        fps = self.nearlive_fps()
        color = "#a7f3d0" if latency <= 0.5 else "#fca5a5"
        self.latency_label.setText(
            f"near-live: camera #{p['camera_index']} <span style='color:{color}'>"
            f"{latency:.2f} s behind live</span> (p50 {np.percentile(lat, 50):.2f}, p95 "
            f"{np.percentile(lat, 95):.2f} s), {fps:.1f} frames/s, {self.nearlive_skipped} skipped")
        self.frame_label.setText(f"live: camera #{p['camera_index']}")

    def nearlive_fps(self, window_s: float = 3.0) -> float:
        t = [x for x in self.nearlive_times if self.nearlive_times and self.nearlive_times[-1] - x <= window_s]
        return (len(t) - 1) / max(t[-1] - t[0], 1e-9) if len(t) > 1 else 0.0

    def nearlive_stats(self) -> dict:
        """Latency p50/p95 (s), frames shown, frames/s over the last 3 s, frames skipped."""
        lat = np.asarray(self.nearlive_latency_s, float)
        return {"frames": self.nearlive_frames, "skipped": self.nearlive_skipped,
                "fps": self.nearlive_fps(),
                "latency_p50_s": float(np.percentile(lat, 50)) if len(lat) else None,
                "latency_p95_s": float(np.percentile(lat, 95)) if len(lat) else None}

    def _nearlive_ended(self, crash: str | None) -> None:
        st = self.nearlive_stats()
        if crash:
            self.latency_label.setText(f"<span style='color:#ef4444'>near-live stopped: {crash}</span>")
            self.error.emit("Near-live", f"The near-live worker stopped: {crash}. Recording goes on.")
        else:
            p50 = st["latency_p50_s"]
            self.latency_label.setText(f"near-live ended: {st['frames']} frames, {st['skipped']} skipped"
                                       + (f", latency p50 {p50:.2f} s" if p50 is not None else ""))
        self._update_controls()

    # ---- state ---------------------------------------------------------------------------------
    def _update_controls(self) -> None:
        has = self.data is not None and self.data.frames > 0
        for w in (self.play_button, self.prev_button, self.next_button, self.slider):
            w.setEnabled(has)
        running = self.batch is not None and self.batch.running
        self.cancel_button.setEnabled(running and not self.batch.stop_event.is_set())
        unfinished = any(resumable(self.batch_results.get(k))
                         for k in range(len(self.batch_sessions)))
        self.resume_button.setEnabled(not running and bool(self.batch_sessions) and unfinished)
        self.redo_button.setEnabled(not running and bool(self.redo_sessions()))

    def shutdown(self) -> None:
        """Stop the children (the window is closing): a batch leaves a resumable file."""
        for job in (self.batch, self.nearlive):
            if job is not None and job.running:
                job.shutdown()
        stop_server_start()                # a preload nobody will use: do not wait for it
        self.close_data()

    def grab_gl(self):
        """[(QImage, widget)] of the visible GL views, for screenshots."""
        out = []
        for v in (self.view_before, self.view_after):
            g = v.grab_gl()
            if g is not None and v.isVisible():
                out.append(g)
        return out
