"""The main window: devices and recording on the left, the views in the middle (live or
playback), session browser, reconstruction (``recon_view``) and calibration as tabs,
device/recording state in the status bar.

One ``RefreshClock`` (30 Hz by default) pulls a ``ViewFrame`` from the current source (live
devices or the playback position) and hands it to the views; nothing redraws per incoming frame.
"""
from __future__ import annotations

from pathlib import Path

from PySide6 import QtCore, QtGui, QtWidgets

from drivers.glove_convert import GloveCalibration, default_calibration

from .calibration_tab import CalibrationTab
from .cloud_view import CloudView
from .devices_panel import DeviceHub, DevicesPanel
from .recon_view import ReconView
from .recording_panel import RecordingPanel
from .session_browser import PlaybackBar, SessionBrowser
from .tactile_view import TactileView
from .workers import FrameSource, LiveSource, RefreshClock, ViewFrame, shutdown_tasks

DEFAULT_REFRESH_HZ = 30.0


class MainWindow(QtWidgets.QMainWindow):
    def __init__(self, sessions_dir: str | Path | None = None, refresh_hz: float = DEFAULT_REFRESH_HZ,
                 use_gl: bool | None = None, oak_settings: dict | None = None) -> None:
        super().__init__()
        self.setWindowTitle("ViTaM capture")
        self.resize(1480, 900)
        self.messages: list[QtWidgets.QMessageBox] = []   # every message box shown (tests read it)
        self.calibration: GloveCalibration = default_calibration()
        self.hub = DeviceHub(self, camera_settings=oak_settings)   # OakConfig fields
        self.hub.error.connect(self.show_error)
        self.live_source = LiveSource(self.hub)
        self.source: FrameSource = self.live_source
        self.sessions_dir = Path(sessions_dir) if sessions_dir else Path.cwd() / "recordings"

        # ---- views ---------------------------------------------------------------------------
        self.tactile = TactileView(self.calibration)
        self.cloud = CloudView(use_gl=use_gl)
        self.banner = QtWidgets.QLabel("")
        self.banner.setObjectName("banner")
        self.banner.setVisible(False)
        self.banner.setStyleSheet("background:#3b2f63; color:#e9e3ff; padding:4px 8px; border-radius:4px")
        view_split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        view_split.addWidget(self._framed("Tactile", self.tactile))
        view_split.addWidget(self._framed("Depth / point cloud", self.cloud))
        view_split.setStretchFactor(0, 3)
        view_split.setStretchFactor(1, 2)
        view_split.setSizes([640, 520])
        self.playback = PlaybackBar(self)
        self.playback.setVisible(False)
        self.playback.live_requested.connect(self.go_live)
        views = QtWidgets.QWidget()
        vl = QtWidgets.QVBoxLayout(views)
        vl.setContentsMargins(0, 0, 0, 0)
        vl.addWidget(self.banner)
        vl.addWidget(view_split, 1)
        vl.addWidget(self.playback)

        self.browser = SessionBrowser(self.sessions_dir)
        self.browser.open_requested.connect(self.open_session)
        self.browser.error.connect(self.show_error)
        self.calib_tab = CalibrationTab(self)
        self.calib_tab.calibration_changed.connect(self.set_calibration)

        self.recon = ReconView(use_gl=use_gl)
        self.recon.error.connect(self.show_error)
        self.browser.reconstruct_requested.connect(self.reconstruct_sessions)
        self.browser.open_reconstruction_requested.connect(self.open_reconstruction)
        self.recon.batch_finished.connect(lambda results: self.browser.refresh())

        self.tabs = QtWidgets.QTabWidget()
        self.tabs.addTab(views, "Views")
        self.tabs.addTab(self.browser, "Sessions")
        self.tabs.addTab(self.recon, "Reconstruction")
        self.tabs.addTab(self.calib_tab, "Calibration")
        self.tabs.currentChanged.connect(self._tab_changed)
        self.setCentralWidget(self.tabs)

        # ---- left dock: devices + recording -----------------------------------------------------
        self.devices = DevicesPanel(self.hub)
        self.recording = RecordingPanel(self)
        self.recording.error.connect(self.show_error)
        self.recording.stopped.connect(lambda path: self.browser.refresh())
        self.browser.active_paths = self._files_being_written
        self.browser.results_dir = self.recon.output_folder
        # Near-live follows the file being written (the recorder's .partial, SWMR).
        self.recording.started.connect(self._recording_started)
        self.recording.stopped.connect(lambda path: self.recon.nearlive_stop())
        left = QtWidgets.QWidget()
        ll = QtWidgets.QVBoxLayout(left)
        ll.setContentsMargins(0, 0, 0, 0)
        ll.addWidget(self.devices)
        ll.addWidget(self.recording)
        ll.addStretch(1)
        dock = QtWidgets.QDockWidget("Devices and recording", self)
        dock.setObjectName("leftDock")
        dock.setFeatures(QtWidgets.QDockWidget.DockWidgetFeature.DockWidgetMovable |
                         QtWidgets.QDockWidget.DockWidgetFeature.DockWidgetFloatable)
        scroll = QtWidgets.QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setWidget(left)
        scroll.setFrameShape(QtWidgets.QFrame.Shape.NoFrame)
        scroll.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        dock.setWidget(scroll)
        dock.setMinimumWidth(340)
        self.addDockWidget(QtCore.Qt.DockWidgetArea.LeftDockWidgetArea, dock)

        # ---- status bar ------------------------------------------------------------------------
        sb = self.statusBar()
        self.sb_glove = QtWidgets.QLabel()
        self.sb_camera = QtWidgets.QLabel()
        self.sb_record = QtWidgets.QLabel()
        self.sb_view = QtWidgets.QLabel()
        for w in (self.sb_glove, self.sb_camera, self.sb_record, self.sb_view):
            w.setTextFormat(QtCore.Qt.TextFormat.RichText)
            sb.addPermanentWidget(w)
        self.sb_record.setMinimumWidth(420)

        # ---- shortcuts -----------------------------------------------------------------------
        self.record_shortcut = QtGui.QShortcut(QtGui.QKeySequence(QtCore.Qt.Key.Key_Space), self)
        self.record_shortcut.activated.connect(self.recording.toggle)
        QtGui.QShortcut(QtGui.QKeySequence("M"), self).activated.connect(self.recording.marker)
        QtGui.QShortcut(QtGui.QKeySequence.StandardKey.Quit, self).activated.connect(self.close)
        if self.cloud.use_gl and hasattr(self.cloud.gl, "key_handler"):
            self.cloud.gl.key_handler = self._gl_key

        # ---- refresh ---------------------------------------------------------------------------
        self.clock = RefreshClock(self.refresh, refresh_hz, self)
        self.clock.start()
        self.status_timer = QtCore.QTimer(self)
        self.status_timer.timeout.connect(self.update_status)
        self.status_timer.start(500)
        self.update_status()

    def _gl_key(self, key: int) -> bool:
        """Shortcuts pressed while the embedded 3-D window has the keyboard focus."""
        if key == QtCore.Qt.Key.Key_Space:
            self.recording.toggle()
            return True
        if key == QtCore.Qt.Key.Key_M:
            self.recording.marker()
            return True
        return False

    @staticmethod
    def _framed(title: str, widget: QtWidgets.QWidget) -> QtWidgets.QGroupBox:
        box = QtWidgets.QGroupBox(title)
        lay = QtWidgets.QVBoxLayout(box)
        lay.setContentsMargins(2, 6, 2, 2)
        lay.addWidget(widget)
        return box

    # ---- messages ---------------------------------------------------------------------------------
    def show_error(self, title: str, text: str) -> QtWidgets.QMessageBox:
        """A non-modal warning box (the app keeps running; tests find it in ``messages``)."""
        box = QtWidgets.QMessageBox(QtWidgets.QMessageBox.Icon.Warning, title, text,
                                    QtWidgets.QMessageBox.StandardButton.Ok, self)
        box.setModal(False)
        box.setAttribute(QtCore.Qt.WidgetAttribute.WA_DeleteOnClose, False)
        box.show()
        self.messages.append(box)
        self.statusBar().showMessage(f"{title}: {text.splitlines()[-1]}", 8000)
        return box

    # ---- sources ------------------------------------------------------------------------------------
    def refresh(self) -> None:
        """One view refresh: pull the latest snapshot, draw what changed."""
        vf: ViewFrame = self.source.snapshot()
        if vf.raw is not None:
            self.tactile.show_frame(vf.raw, vf.glove_key, vf.t_s)
        if vf.camera is not None or vf.meshes:
            self.cloud.show_frame(vf.camera, vf.camera_key, vf.meshes)
        if self.source is not self.live_source:
            self.playback.sync_from_source()

    def open_session(self, path: str) -> None:
        """Open a session for playback (in the background; errors show a message box)."""
        self.playback.open(path, on_open=self._playback_opened)

    def _playback_opened(self, source) -> None:
        self.source = source
        self.tactile.clear_history()
        self.playback.setVisible(True)
        self.banner.setText(f"PLAYBACK  {source.path.name}  - views show the recording; "
                            f"\u201cBack to live\u201d returns to the devices")
        self.banner.setVisible(True)
        self.tabs.setCurrentIndex(0)
        if source.calibration is not None:
            self.tactile.set_calibration(source.calibration)

    def go_live(self) -> None:
        self.playback.close_source()
        self.source = self.live_source
        self.tactile.clear_history()
        self.tactile.set_calibration(self.calibration)
        self.playback.setVisible(False)
        self.banner.setVisible(False)

    def reconstruct_sessions(self, paths: list) -> None:
        """Reconstruct sessions in the background worker; the Reconstruction tab follows."""
        if self.recon.run_batch(list(paths)) is not None:
            self.tabs.setCurrentWidget(self.recon)

    def open_reconstruction(self, path: str) -> None:
        """Show a session's reconstruction (a session or a .recon.h5) in its tab."""
        self.recon.open(path, on_done=lambda data: self.tabs.setCurrentWidget(self.recon))

    def _files_being_written(self) -> list[str]:
        rec = self.recording.recorder
        if rec is None:
            return []
        try:
            return [str(rec.status().path)]
        except Exception:
            return []

    def _recording_started(self, final_path: str) -> None:
        rec = self.recording.recorder
        if rec is None or not self.recon.nearlive_check.isChecked():
            return
        self.recon.nearlive_start(rec.status().path)

    def set_calibration(self, calib: GloveCalibration) -> None:
        self.calibration = calib
        if self.source is self.live_source:
            self.tactile.set_calibration(calib)

    def _tab_changed(self, i: int) -> None:
        if self.tabs.widget(i) is self.browser:
            self.browser.refresh()

    # ---- status bar ---------------------------------------------------------------------------------
    def update_status(self) -> None:
        from .devices_panel import STATE_COLORS

        for which, label in (("glove", self.sb_glove), ("camera", self.sb_camera)):
            st = self.hub.state(which)
            rate = self.devices.rates.get(which, 0.0)
            color = STATE_COLORS.get(st, "#9ca3af")
            extra = f" {rate:.0f} Hz" if getattr(self.hub, which) is not None else ""
            label.setText(f"<span style='color:{color}'>&#9679;</span> {which}: {st}{extra}")
        self.sb_record.setText(self.recording.status_html())
        s = self.clock.stats()
        self.sb_view.setText(f"views {s['refresh_hz']:.0f} Hz, {s['frame_ms_mean']:.1f} ms")

    def grab_window(self) -> QtGui.QPixmap:
        """The window as a pixmap, the 3-D view's GL framebuffer painted in (QWidget.grab does
        not capture the embedded GL window)."""
        pix = self.grab()
        gls = [self.cloud.grab_gl()] + self.recon.grab_gl()
        for gl in gls:
            if gl is None:
                continue
            img, widget = gl
            if widget.isVisible() and not img.isNull():
                top_left = widget.mapTo(self, QtCore.QPoint(0, 0))
                painter = QtGui.QPainter(pix)
                painter.drawImage(QtCore.QRect(top_left, widget.size()), img)
                painter.end()
        return pix

    # ---- lifecycle ---------------------------------------------------------------------------------
    def start_demo(self, camera_spec: str | None = None) -> None:
        """Virtual glove + replay camera, as `capture gui --demo`."""
        self.devices.set_glove_spec("emulated")
        self.hub.connect_glove("emulated")
        spec = camera_spec if camera_spec is not None else demo_camera_spec()
        if spec:
            self.devices.set_camera_spec(spec)
            self.hub.connect_camera(spec)

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:
        self.clock.stop()
        self.status_timer.stop()
        self.recording.shutdown()
        # The devices go before the children: nothing reads them any more, and left open while
        # the children end they would only log dropped frames.
        self.hub.close()
        self.recon.shutdown()
        self.playback.close_source()
        self.devices.shutdown()
        # Late results are dropped (no signal to the destroyed widgets), then wait for the threads.
        shutdown_tasks()
        super().closeEvent(event)


DEMO_CAMERA = "synthetic:30"


def demo_camera_spec() -> str:
    """The camera of `capture gui --demo`: the drivers' procedural depth source at 30 fps (made
    by the project itself, no files needed). Any replay:PATH works the same way."""
    return DEMO_CAMERA
