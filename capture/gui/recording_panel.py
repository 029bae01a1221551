"""Recording panel: session name and metadata fields, record/stop (space bar), marker (M),
elapsed time, file size, rates, drops and skew per stream.

Recording is ``sessions.record``, the same procedure as `capture record`: the panel fills a
``RecordRequest`` and records the app's devices as borrowed devices (they keep streaming to the
views after a stop), so a lost glove reconnects and the file holds the same things as from the
command line. The recorder runs its own device-pump and writer threads; the GUI only starts it
(in a background task), polls its non-blocking ``status()`` twice a second and stops it (again
in the background).
"""
from __future__ import annotations

import datetime as _dt
import html
import re
from pathlib import Path

from PySide6 import QtCore, QtWidgets

from sessions.record import RecordDevices, RecordRequest, Recording
from sessions.record_types import LIVE_READER_FLUSH_INTERVAL_S, RecorderConfig

from .workers import run_in_background

_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def default_session_name() -> str:
    """UTC timestamp, as `capture record` names its files."""
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")


def session_path(folder: str | Path, name: str) -> Path:
    """``folder/name.h5`` with a file-system safe name."""
    stem = _SAFE.sub("_", name.strip()).strip("._") or default_session_name()
    if stem.endswith(".h5"):
        stem = stem[:-3]
    return Path(folder) / f"{stem}.h5"


class RecordingPanel(QtWidgets.QGroupBox):
    """Signals: ``started(path)``, ``stopped(path)``, ``error(title, text)``."""

    started = QtCore.Signal(str)
    stopped = QtCore.Signal(str)
    error = QtCore.Signal(str, str)

    def __init__(self, window) -> None:
        super().__init__("Recording")
        self.window = window
        self.hub = window.hub
        self.recorder = None            # the running sessions.record.Recording
        self.last_path: Path | None = None
        self.last_status = None
        self._busy = False

        self.name = QtWidgets.QLineEdit()
        self.name.setPlaceholderText("(UTC time stamp)")
        self.folder = QtWidgets.QLineEdit(str(window.sessions_dir))
        browse = QtWidgets.QToolButton(text="\u2026")
        browse.clicked.connect(self._browse)
        self.subject = QtWidgets.QLineEdit()
        self.object_ = QtWidgets.QLineEdit()
        self.task = QtWidgets.QLineEdit()
        self.notes = QtWidgets.QLineEdit()
        self.record_button = QtWidgets.QPushButton("\u25cf  Record   (space)")
        self.record_button.setObjectName("recordButton")
        self.record_button.setMinimumHeight(36)
        self.record_button.clicked.connect(self.toggle)
        self.marker_button = QtWidgets.QPushButton("Marker  (M)")
        self.marker_button.clicked.connect(self.marker)
        self.marker_text = QtWidgets.QLineEdit()
        self.marker_text.setPlaceholderText("marker text (optional)")
        self.elapsed = QtWidgets.QLabel("00:00")
        self.elapsed.setObjectName("elapsed")
        self.elapsed.setStyleSheet("font-size: 20pt; font-weight: 600")
        self.details = QtWidgets.QLabel("not recording")
        self.details.setWordWrap(True)
        self.details.setTextFormat(QtCore.Qt.TextFormat.RichText)

        form = QtWidgets.QFormLayout()
        form.addRow("Name", self.name)
        folder_row = QtWidgets.QHBoxLayout()
        folder_row.addWidget(self.folder, 1)
        folder_row.addWidget(browse)
        form.addRow("Folder", folder_row)
        form.addRow("Subject", self.subject)
        form.addRow("Object", self.object_)
        form.addRow("Task", self.task)
        form.addRow("Notes", self.notes)
        lay = QtWidgets.QVBoxLayout(self)
        lay.addLayout(form)
        lay.addWidget(self.record_button)
        mrow = QtWidgets.QHBoxLayout()
        mrow.addWidget(self.marker_text, 1)
        mrow.addWidget(self.marker_button)
        lay.addLayout(mrow)
        lay.addWidget(self.elapsed, 0, QtCore.Qt.AlignmentFlag.AlignHCenter)
        lay.addWidget(self.details)

        self.timer = QtCore.QTimer(self)
        self.timer.timeout.connect(self.poll)
        self.timer.start(500)
        self._update_buttons()

    # ---- state ---------------------------------------------------------------------------------
    @property
    def is_recording(self) -> bool:
        return self.recorder is not None

    def _browse(self) -> None:
        d = QtWidgets.QFileDialog.getExistingDirectory(self, "Session folder", self.folder.text())
        if d:
            self.folder.setText(d)

    def metadata(self) -> dict:
        return {"subject": self.subject.text().strip(), "object": self.object_.text().strip(),
                "task": self.task.text().strip(), "notes": self.notes.text().strip(),
                "recorded_with": "capture gui"}

    def _update_buttons(self) -> None:
        rec = self.is_recording
        locked = rec or self._busy
        if locked != self.hub.locked:
            self.hub.locked = locked
            self.hub.changed.emit()     # the devices panel greys out its buttons
        self.record_button.setText("\u25a0  Stop   (space)" if rec else "\u25cf  Record   (space)")
        self.record_button.setStyleSheet(
            "background:#b91c1c; color:white; font-weight:600" if rec else
            "background:#374151; color:#fca5a5; font-weight:600")
        self.record_button.setEnabled(not self._busy)
        self.marker_button.setEnabled(rec and not self._busy)
        for w in (self.name, self.folder, self.subject, self.object_, self.task, self.notes):
            w.setEnabled(not rec and not self._busy)

    # ---- actions -------------------------------------------------------------------------------
    def toggle(self) -> None:
        if self._busy:
            return
        if self.is_recording:
            self.stop()
        else:
            self.start()

    @property
    def followed_live(self) -> bool:
        """Near-live will follow the file (the Reconstruction tab's switch): flush it often."""
        recon = getattr(self.window, "recon", None)
        return recon is not None and recon.nearlive_check.isChecked()

    def start(self):
        """Start recording the connected devices into folder/name.h5 (in the background)."""
        if self._busy or self.is_recording:
            return None
        if getattr(self.window, "source", None) is not getattr(self.window, "live_source", None):
            self.error.emit("Recording", "Playback is open: go back to live before recording.")
            return None
        glove, camera = self.hub.glove, self.hub.camera
        if glove is None and camera is None:
            self.error.emit("Recording", "Nothing to record: connect the glove and/or a camera "
                                         "in the Devices panel first.")
            return None
        path = session_path(self.folder.text().strip() or ".", self.name.text() or default_session_name())
        meta = self.metadata()
        calib = getattr(self.window, "calibration", None)
        # The request names what is recorded as the devices panel spelled it.
        glove_spec = None if glove is None else (self.hub.glove_spec or str(glove))
        camera_spec = None if camera is None else (self.hub.camera_spec or str(camera))
        self._busy = True
        self._update_buttons()

        recorder = (RecorderConfig(flush_interval_s=LIVE_READER_FLUSH_INTERVAL_S)
                    if self.followed_live else RecorderConfig())

        def work(task):
            req = RecordRequest(out=path, glove=glove_spec, camera=camera_spec, metadata=meta,
                                calibration=calib, recorder=recorder)
            return Recording(req, RecordDevices.borrowed(glove, camera)).start()

        def done(rec):
            self._busy = False
            self.recorder = rec
            self.last_path = Path(rec.final_path)
            self._update_buttons()
            self.poll()
            self.started.emit(str(rec.final_path))

        def failed(msg):
            self._busy = False
            self._update_buttons()
            self.error.emit("Recording", f"Could not start recording to {path}:\n{msg}")

        return run_in_background(work, done, failed, name="recorder-start")

    def stop(self):
        """Stop and finalise the file (in the background)."""
        rec = self.recorder
        if rec is None or self._busy:
            return None
        self._busy = True
        self._update_buttons()

        def work(task):
            rec.stop(wait=True, timeout=60.0)
            return rec

        def done(rec):
            self._busy = False
            self.recorder = None
            st = rec.status()
            self.last_status = st
            self.last_path = Path(rec.result_path) if rec.result_path else Path(rec.final_path)
            self._update_buttons()
            self._show_status(st, final=True)
            if rec.error:
                self.error.emit("Recording", rec.error)
            self.stopped.emit(str(self.last_path))

        def failed(msg):
            self._busy = False
            self.recorder = None
            self._update_buttons()
            self.error.emit("Recording", f"Stopping the recording failed:\n{msg}")

        return run_in_background(work, done, failed, name="recorder-stop")

    def marker(self) -> None:
        if self.recorder is not None:
            text = self.marker_text.text().strip() or "marker"
            self.recorder.marker(text)
            self.window.statusBar().showMessage(f"marker: {text}", 3000)

    def poll(self) -> None:
        """Twice a second: the recorder's status snapshot; a recorder that stopped by itself
        (duration, device end, disk full) is wound up."""
        rec = self.recorder
        if rec is None:
            if not self._busy:   # keep device queues short while nothing records them
                for dev in (self.hub.glove, self.hub.camera):
                    if dev is not None:
                        dev.read_available()
            return
        st = rec.status()
        self.last_status = st
        self._show_status(st)
        if rec.done and not self._busy:
            self.stop()

    # ---- display -------------------------------------------------------------------------------
    def _show_status(self, st, final: bool = False) -> None:
        m, s = divmod(int(st.elapsed_s), 60)
        self.elapsed.setText(f"{m:02d}:{s:02d}")
        self.elapsed.setStyleSheet("font-size: 20pt; font-weight: 600; color: %s"
                                   % ("#ef4444" if self.is_recording else "#d1d5db"))
        rows = [f"<b>{st.state}</b> &nbsp; {Path(st.final_path).name} &nbsp; {st.file_bytes / 1e6:.2f} MB"]
        for name, ss in st.streams.items():
            unit = "Hz" if name == "glove" else "fps"
            drop_color = "#ef4444" if ss.dropped else "#9ca3af"
            causes = ", ".join(f"{n} {c.replace('_', ' ')}" for c, n in ss.lost.items() if n)
            bad = ss.state in ("failed", "lost", "stalled") or ss.note or ss.not_recorded
            rows.append(f"{name}: {ss.rate_hz:.1f} {unit}, {ss.frames} frames, "
                        f"<span style='color:{drop_color}'>{ss.dropped} dropped"
                        + (f" ({causes})" if causes else "") + "</span>"
                        + ("" if ss.state in ("streaming", "-") else
                           f" <span style='color:{'#ef4444' if bad else '#9ca3af'}'>"
                           f"[{ss.state}]</span>"))
            if ss.not_recorded:
                rows.append(f"<span style='color:#ef4444'>{name}: {ss.not_recorded} frames "
                            f"received but not recorded</span>")
            if ss.note:
                rows.append(f"<span style='color:#ef4444'>{name}: {html.escape(str(ss.note))}</span>")
        if st.skew_ms is not None:
            rows.append(f"skew {st.skew_ms:+.1f} ms (max {st.max_skew_ms or 0:.1f} ms)")
        if st.error:
            rows.append(f"<span style='color:#ef4444'>{st.error}</span>")
        if final:
            rows.insert(0, "saved" if not st.error else "stopped")
        self.details.setText("<br>".join(rows))

    def status_html(self) -> str:
        """One line for the main window's status bar."""
        st = self.last_status
        if self.recorder is None:
            if st is not None and self.last_path is not None:
                return f"last recording: {self.last_path.name}"
            return "not recording"
        if st is None:
            return "<span style='color:#ef4444'>&#9679;</span> starting\u2026"
        m, s = divmod(int(st.elapsed_s), 60)
        parts = [f"<span style='color:#ef4444'>&#9679; REC</span> {m:02d}:{s:02d}",
                 f"{st.file_bytes / 1e6:.1f} MB"]
        for name, ss in st.streams.items():
            flag = "" if ss.state in ("streaming", "-") else f" [{ss.state}]"
            parts.append(f"{name} {ss.rate_hz:.0f}/s drop {ss.dropped}{flag}")
        if st.skew_ms is not None:
            parts.append(f"skew {st.skew_ms:+.0f} ms")
        return " | ".join(parts)

    def shutdown(self) -> None:
        """Stop a running recording synchronously (window closing): the file is finalised."""
        rec, self.recorder = self.recorder, None
        self.timer.stop()
        if rec is not None:
            rec.stop(wait=True, timeout=30.0)

