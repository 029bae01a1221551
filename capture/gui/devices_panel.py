"""Devices panel: pick, connect and watch the glove and the depth camera.

The devices themselves come from the source table (``sessions.sources``: spec -> config ->
device); ``DeviceHub`` only owns the objects for the app, opens/closes them in background
threads and announces changes. Device specs are the CLI's, and the pickers' fixed entries and
scans come from the same table (``SOURCES.choices`` / ``SOURCES.discover``).
"""
from __future__ import annotations

from PySide6 import QtCore, QtWidgets

from drivers.oak import (RESOLUTIONS, SIZE_SETTINGS, OakConfig, flag_name, is_oak_spec,
                         oak_settings_fields)
from drivers.sources import EMULATED
from sessions.sources import SOURCES, open_glove

from .workers import run_in_background

VIRTUAL_GLOVE = next(label for label, spec in SOURCES.choices("glove") if spec == EMULATED)
STATE_COLORS = {
    "disconnected": "#6b7280", "connecting": "#eab308", "closed": "#6b7280", "open": "#60a5fa",
    "streaming": "#22c55e", "reconnecting": "#f59e0b", "lost": "#ef4444", "finished": "#a78bfa",
    "error": "#ef4444",
}


COLOR_SIZES = ((640, 400), (640, 480), (1280, 720), (1280, 800), (1920, 1080))


def open_camera_spec(spec: str, oak_settings: dict | None = None):
    """A camera device for a CLI camera spec (None for 'none'), not yet started; an OAK gets
    ``oak_settings`` (OakConfig fields)."""
    settings = dict(oak_settings or {}) if is_oak_spec(spec) else {}
    return SOURCES.open(spec, "camera", **settings)


class OakSettingsForm(QtWidgets.QWidget):
    """One control per OakConfig setting, generated from the dataclass' field metadata (the
    same metadata the ``--oak-*`` flags come from): a check box for a switch, a list for a
    choice or a size, a spin box for a number ("preset" = keep the stereo preset's value).

    ``values()`` returns the settings that differ from OakConfig's defaults; ``set_values``
    shows a settings dict."""

    def __init__(self, values: dict | None = None, parent=None) -> None:
        super().__init__(parent)
        self.widgets: dict[str, QtWidgets.QWidget] = {}
        self.defaults = OakConfig()
        form = QtWidgets.QFormLayout(self)
        form.setFieldGrowthPolicy(QtWidgets.QFormLayout.FieldGrowthPolicy.AllNonFixedFieldsGrow)
        for flag, wf, hf, help_text in SIZE_SETTINGS:
            box = QtWidgets.QComboBox()
            for w, h in (RESOLUTIONS if wf == "width" else COLOR_SIZES):
                box.addItem(f"{w}x{h}", f"{w}x{h}")   # Qt keeps strings as they are
            box.setToolTip(help_text)
            self.widgets[f"{wf}:{hf}"] = box
            form.addRow(flag.replace("-", " "), box)
        for f in oak_settings_fields():
            md = f.metadata
            if md["kind"] == "bool":
                w = QtWidgets.QCheckBox()
            elif md["kind"] == "choice":
                w = QtWidgets.QComboBox()
                if f.default is None:
                    w.addItem("preset", None)
                for c in md["choices"]:
                    w.addItem(c, c)
            else:
                whole = md["kind"] == "int"
                w = QtWidgets.QSpinBox() if whole else QtWidgets.QDoubleSpinBox()
                step = 1 if whole else 0.05
                lo = md["min"] if md["min"] is not None else (-(2 ** 31) if whole else -1e9)
                hi = md["max"] if md["max"] is not None else (2 ** 31 - 1 if whole else 1e9)
                if not whole:
                    w.setDecimals(2)
                    w.setSingleStep(step)
                    if md["min_open"]:
                        lo += step
                if f.default is None:        # one step below the range stands for "unset"
                    lo -= step
                    w.setSpecialValueText("preset" if "preset" in md["unset"] else "off (unset)")
                w.setRange(lo, hi)
                if md["unit"]:
                    w.setSuffix(f" {md['unit']}")
            w.setToolTip(f"{md['help']} (--oak-{flag_name(f)})")
            self.widgets[f.name] = w
            form.addRow(f.name.replace("_", " "), w)
        self.set_values(values or {})

    def set_values(self, values: dict) -> None:
        cfg = {**self.defaults.to_dict(), **values}
        for key, w in self.widgets.items():
            if ":" in key:
                wf, hf = key.split(":")
                size = f"{int(cfg[wf])}x{int(cfg[hf])}"
                i = w.findData(size)
                if i < 0:
                    w.addItem(size, size)
                    i = w.count() - 1
                w.setCurrentIndex(i)
                continue
            v = cfg[key]
            if isinstance(w, QtWidgets.QCheckBox):
                w.setChecked(bool(v))
            elif isinstance(w, QtWidgets.QComboBox):
                w.setCurrentIndex(max(0, w.findData(v)))
            else:
                w.setValue(w.minimum() if v is None else v)

    def values(self) -> dict:
        out: dict = {}
        fields_by_name = {f.name: f for f in oak_settings_fields()}
        for key, w in self.widgets.items():
            if ":" in key:
                wf, hf = key.split(":")
                out[wf], out[hf] = (int(v) for v in str(w.currentData()).split("x"))
                continue
            f = fields_by_name[key]
            if isinstance(w, QtWidgets.QCheckBox):
                v = w.isChecked()
            elif isinstance(w, QtWidgets.QComboBox):
                v = w.currentData()
            else:
                v = None if (f.default is None and w.value() == w.minimum()) else w.value()
                if v is not None and f.metadata["kind"] == "int":
                    v = int(v)
            out[key] = v
        d = self.defaults
        return {k: v for k, v in out.items() if v != getattr(d, k)}


class DeviceHub(QtCore.QObject):
    """Owns the app's glove and camera device objects.

    Signals: ``changed()`` after a device was connected or disconnected; ``error(title, text)``
    when connecting failed (the previous device, if any, stays closed)."""

    changed = QtCore.Signal()
    error = QtCore.Signal(str, str)

    def __init__(self, parent=None, camera_settings: dict | None = None) -> None:
        super().__init__(parent)
        self.glove = None
        self.camera = None
        self.glove_spec: str | None = None
        self.camera_spec: str | None = None
        self.pending: dict[str, bool] = {"glove": False, "camera": False}
        # OakConfig fields an OAK camera is opened with (the panel's "OAK settings")
        self.camera_settings: dict = dict(camera_settings or {})
        self.locked = False   # True while recording: the recorder reads these devices
        self.tasks = []

    # ---- glove ----------------------------------------------------------------------------------
    def connect_glove(self, spec: str):
        spec = (spec or "").strip()
        if not spec:
            self.error.emit("Glove", "No glove port given: pick a discovered port, type a port "
                            "path or URL, or choose the virtual glove.")
            return None
        self.disconnect_glove()
        self.pending["glove"] = True
        self.changed.emit()

        def work(task):
            # a real glove on a port or URL comes back by itself after an unplug, as in
            # `capture record`; the virtual glove cannot be unplugged
            g = open_glove(spec) if spec == EMULATED else open_glove(spec, reconnect=True)
            try:
                g.start()
            except BaseException:
                g.close()
                raise
            return g

        def done(g):
            self.pending["glove"] = False
            self.glove, self.glove_spec = g, spec
            self.changed.emit()

        def failed(msg):
            self.pending["glove"] = False
            self.changed.emit()
            self.error.emit("Glove", f"Could not connect the glove on {spec!r}:\n{msg}")

        t = run_in_background(work, done, failed, name="open-glove")
        t.on_dropped = lambda g: g.close()   # opened after the window closed
        self.tasks.append(t)
        return t

    def disconnect_glove(self) -> None:
        g, self.glove, self.glove_spec = self.glove, None, None
        if g is not None:
            g.close()
            self.changed.emit()

    # ---- camera ---------------------------------------------------------------------------------
    def connect_camera(self, spec: str):
        spec = (spec or "").strip()
        self.disconnect_camera()
        if spec in ("", "none"):
            return None
        self.pending["camera"] = True
        self.changed.emit()

        settings = dict(self.camera_settings)

        def work(task):
            cam = open_camera_spec(spec, settings)
            try:
                cam.start()
            except BaseException:
                cam.close()
                raise
            return cam

        def done(cam):
            self.pending["camera"] = False
            self.camera, self.camera_spec = cam, spec
            self.changed.emit()

        def failed(msg):
            self.pending["camera"] = False
            self.changed.emit()
            self.error.emit("Camera", f"Could not open the camera {spec!r}:\n{msg}")

        t = run_in_background(work, done, failed, name="open-camera")
        t.on_dropped = lambda cam: cam.close()
        self.tasks.append(t)
        return t

    def disconnect_camera(self) -> None:
        c, self.camera, self.camera_spec = self.camera, None, None
        if c is not None:
            c.close()
            self.changed.emit()

    def close(self) -> None:
        self.disconnect_glove()
        self.disconnect_camera()

    # ---- state for indicators -------------------------------------------------------------------
    def state(self, which: str) -> str:
        dev = getattr(self, which)
        if self.pending[which]:
            return "connecting"
        if dev is None:
            return "disconnected"
        return str(getattr(dev.state, "value", dev.state))


def discover_gloves() -> list[tuple[str, str]]:
    """(label, spec) of the serial ports the glove driver sees (none on a bare machine)."""
    return SOURCES.discover("glove")


def discover_cameras() -> list[tuple[str, str]]:
    """(label, spec) of attached OAK cameras (empty when depthai or the driver is missing)."""
    return SOURCES.discover("camera")


class StateLamp(QtWidgets.QLabel):
    """A coloured dot plus the state word."""

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.set_state("disconnected")

    def set_state(self, state: str, detail: str = "") -> None:
        color = STATE_COLORS.get(state, "#9ca3af")
        self.state = state
        self.setText(f"<span style='color:{color}; font-size:15pt'>&#9679;</span> "
                     f"<b>{state}</b> {detail}")


class DevicesPanel(QtWidgets.QWidget):
    """Glove and camera pickers with connect/disconnect and per-device state."""

    def __init__(self, hub: DeviceHub, parent=None) -> None:
        super().__init__(parent)
        self.hub = hub
        self._last_frames = {"glove": (0, 0.0), "camera": (0, 0.0)}
        self.rates = {"glove": 0.0, "camera": 0.0}

        # glove
        self.glove_box = QtWidgets.QComboBox()
        self.glove_box.setEditable(True)
        self.glove_box.setInsertPolicy(QtWidgets.QComboBox.InsertPolicy.NoInsert)
        self.glove_box.lineEdit().setPlaceholderText("port, socket://HOST:PORT or virtual")
        self.glove_box.setToolTip("A glove source: " + SOURCES.help("glove", exclude=("none",))
                                  + "\n" + SOURCES.help_lines("glove", exclude=("none",)))
        self.glove_refresh = QtWidgets.QToolButton(text="\u21bb")
        self.glove_refresh.setToolTip("Rescan serial ports")
        self.glove_refresh.clicked.connect(self.refresh_ports)
        self.glove_button = QtWidgets.QPushButton("Connect")
        self.glove_button.clicked.connect(self._toggle_glove)
        self.glove_lamp = StateLamp()
        self.glove_stats = QtWidgets.QLabel("")
        self.glove_stats.setStyleSheet("color: #9aa0aa")

        # camera
        self.camera_box = QtWidgets.QComboBox()
        self.camera_box.setEditable(True)
        self.camera_box.setInsertPolicy(QtWidgets.QComboBox.InsertPolicy.NoInsert)
        self.camera_box.setToolTip("A camera source: " + SOURCES.help("camera")
                                   + "\n" + SOURCES.help_lines("camera"))
        self.camera_browse = QtWidgets.QToolButton(text="\u2026")
        self.camera_browse.setToolTip("Replay a session file or a HOT sequence folder")
        self.camera_browse.setPopupMode(QtWidgets.QToolButton.ToolButtonPopupMode.InstantPopup)
        menu = QtWidgets.QMenu(self.camera_browse)
        menu.addAction("Replay a session file\u2026", self._browse_replay)
        menu.addAction("Replay a HOT sequence folder\u2026", self._browse_hot)
        self.camera_browse.setMenu(menu)
        self.camera_button = QtWidgets.QPushButton("Connect")
        self.camera_button.clicked.connect(self._toggle_camera)
        self.camera_settings_button = QtWidgets.QToolButton(text="\u2699")
        self.camera_settings_button.setToolTip("OAK camera settings (resolution, fps, filters, "
                                               "IR, colour); used when an OAK is connected")
        self.camera_settings_button.clicked.connect(self.edit_camera_settings)
        self.camera_lamp = StateLamp()
        self.camera_stats = QtWidgets.QLabel("")
        self.camera_stats.setStyleSheet("color: #9aa0aa")

        form = QtWidgets.QGridLayout(self)
        form.setContentsMargins(6, 6, 6, 6)
        glove_group = QtWidgets.QGroupBox("Glove")
        g = QtWidgets.QGridLayout(glove_group)
        g.addWidget(self.glove_box, 0, 0)
        g.addWidget(self.glove_refresh, 0, 1)
        g.addWidget(self.glove_button, 0, 2)
        g.addWidget(self.glove_lamp, 1, 0, 1, 3)
        g.addWidget(self.glove_stats, 2, 0, 1, 3)
        g.setColumnStretch(0, 1)
        camera_group = QtWidgets.QGroupBox("Depth camera")
        c = QtWidgets.QGridLayout(camera_group)
        self.camera_refresh = QtWidgets.QToolButton(text="\u21bb")
        self.camera_refresh.setToolTip("Rescan OAK cameras")
        self.camera_refresh.clicked.connect(lambda: self.refresh_cameras(scan=True))
        c.addWidget(self.camera_box, 0, 0)
        c.addWidget(self.camera_refresh, 0, 1)
        c.addWidget(self.camera_browse, 0, 2)
        c.addWidget(self.camera_settings_button, 0, 3)
        c.addWidget(self.camera_button, 0, 4)
        c.addWidget(self.camera_lamp, 1, 0, 1, 5)
        c.addWidget(self.camera_stats, 2, 0, 1, 5)
        c.setColumnStretch(0, 1)
        form.addWidget(glove_group, 0, 0)
        form.addWidget(camera_group, 1, 0)

        self.refresh_ports()
        self.refresh_cameras()
        hub.changed.connect(self.update_state)
        self.timer = QtCore.QTimer(self)
        self.timer.timeout.connect(self.update_state)
        self.timer.start(500)
        self.update_state()

    # ---- pickers --------------------------------------------------------------------------------
    def refresh_ports(self) -> None:
        current = self.glove_box.currentText()
        self.glove_box.clear()
        for label, spec in SOURCES.choices("glove") + discover_gloves():
            self.glove_box.addItem(label, spec)
        if current and current != VIRTUAL_GLOVE:
            self.glove_box.setEditText(current)

    def refresh_cameras(self, scan: bool = False):
        """Base entries; with ``scan`` (the rescan button) the attached OAKs are listed when the
        background scan returns. There is no scan at start-up: depthai's device search can hang
        while holding Python's GIL (seen after repeated searches in one process), which would
        freeze the whole app; "OAK (first attached)" opens a camera without one."""
        self.camera_box.clear()
        for label, spec in SOURCES.choices("camera"):
            self.camera_box.addItem(label, spec)
        if not scan:
            return None

        def add(found) -> None:
            for label, spec in found:
                if self.camera_box.findData(spec) < 0:
                    self.camera_box.addItem(label, spec)
            self.window().statusBar().showMessage(f"{len(found)} OAK camera(s) found", 4000) \
                if hasattr(self.window(), "statusBar") else None

        self._discovery = run_in_background(lambda task: discover_cameras(), add, None,
                                            name="discover-oak")
        return self._discovery

    def shutdown(self, timeout: float = 5.0) -> None:
        """Wait for a running OAK scan: a thread still inside depthai when Python exits aborts
        the process."""
        self.timer.stop()
        t = getattr(self, "_discovery", None)
        if t is not None:
            t.wait(timeout)

    def glove_spec(self) -> str:
        text = self.glove_box.currentText().strip()
        i = self.glove_box.findText(text)
        if i >= 0 and self.glove_box.itemData(i):
            return str(self.glove_box.itemData(i))
        if text.lower() in ("virtual", EMULATED, VIRTUAL_GLOVE):
            return EMULATED
        return text

    def camera_spec(self) -> str:
        text = self.camera_box.currentText().strip()
        i = self.camera_box.findText(text)
        if i >= 0 and self.camera_box.itemData(i):
            return str(self.camera_box.itemData(i))
        return text

    def set_glove_spec(self, spec: str) -> None:
        i = self.glove_box.findData(spec)
        if i >= 0:
            self.glove_box.setCurrentIndex(i)
        else:
            self.glove_box.setEditText(spec)

    def set_camera_spec(self, spec: str) -> None:
        i = self.camera_box.findData(spec)
        if i >= 0:
            self.camera_box.setCurrentIndex(i)
        else:
            self.camera_box.addItem(spec, spec)
            self.camera_box.setCurrentIndex(self.camera_box.count() - 1)

    def _browse_replay(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self, "Replay a session", "", "Session files (*.h5 *.hdf5);;All files (*)")
        if path:
            self.set_camera_spec(f"replay:{path}")

    def _browse_hot(self) -> None:
        path = QtWidgets.QFileDialog.getExistingDirectory(self, "Replay a HOT sequence (DepthNNN folder)")
        if path:
            self.set_camera_spec(f"replay:{path}")

    # ---- OAK settings -----------------------------------------------------------------------------
    def settings_dialog(self) -> tuple[QtWidgets.QDialog, OakSettingsForm]:
        """The OAK settings dialog (not shown): a form over the hub's current settings."""
        dlg = QtWidgets.QDialog(self)
        dlg.setWindowTitle("OAK camera settings")
        form = OakSettingsForm(self.hub.camera_settings)
        scroll = QtWidgets.QScrollArea()
        scroll.setWidget(form)
        scroll.setWidgetResizable(True)
        buttons = QtWidgets.QDialogButtonBox(
            QtWidgets.QDialogButtonBox.StandardButton.Ok
            | QtWidgets.QDialogButtonBox.StandardButton.Cancel
            | QtWidgets.QDialogButtonBox.StandardButton.RestoreDefaults)
        buttons.accepted.connect(dlg.accept)
        buttons.rejected.connect(dlg.reject)
        buttons.button(QtWidgets.QDialogButtonBox.StandardButton.RestoreDefaults).clicked.connect(
            lambda: form.set_values({}))
        lay = QtWidgets.QVBoxLayout(dlg)
        lay.addWidget(QtWidgets.QLabel("Applied when an OAK camera is connected (reconnect to "
                                       "change a running one)."))
        lay.addWidget(scroll)
        lay.addWidget(buttons)
        dlg.resize(420, 560)
        return dlg, form

    def apply_camera_settings(self, values: dict) -> bool:
        """Take ``values`` as the OAK settings when they make a valid OakConfig; False (and an
        error message) when they do not."""
        try:
            OakConfig(**values)
        except (TypeError, ValueError) as e:
            self.hub.error.emit("Camera", f"OAK settings refused: {e}")
            return False
        self.hub.camera_settings = dict(values)
        return True

    def edit_camera_settings(self) -> None:
        dlg, form = self.settings_dialog()
        if dlg.exec() == QtWidgets.QDialog.DialogCode.Accepted:
            self.apply_camera_settings(form.values())

    # ---- buttons --------------------------------------------------------------------------------
    def _toggle_glove(self) -> None:
        if self.hub.glove is not None:
            self.hub.disconnect_glove()
        else:
            self.hub.connect_glove(self.glove_spec())

    def _toggle_camera(self) -> None:
        if self.hub.camera is not None:
            self.hub.disconnect_camera()
        else:
            self.hub.connect_camera(self.camera_spec())

    # ---- indicators -------------------------------------------------------------------------------
    def _stats(self, which: str, dev) -> str:
        if dev is None:
            self._last_frames[which] = (0, 0.0)
            self.rates[which] = 0.0
            return ""
        c = dev.counters
        now = QtCore.QDateTime.currentMSecsSinceEpoch() / 1e3
        n0, t0 = self._last_frames[which]
        if t0 and now > t0 and c.frames >= n0:
            rate = (c.frames - n0) / (now - t0)
            self.rates[which] = 0.5 * self.rates[which] + 0.5 * rate if self.rates[which] else rate
        self._last_frames[which] = (c.frames, now)
        parts = [f"{self.rates[which]:.1f} Hz", f"frames {c.frames}"]
        for name in ("checksum_errors", "read_errors", "reconnects"):
            v = getattr(c, name, 0)
            if v:
                parts.append(f"{name.replace('_', ' ')} {v}")
        return "   ".join(parts)

    def update_state(self) -> None:
        for which, lamp, button, stats, box in (
                ("glove", self.glove_lamp, self.glove_button, self.glove_stats, self.glove_box),
                ("camera", self.camera_lamp, self.camera_button, self.camera_stats, self.camera_box)):
            state = self.hub.state(which)
            dev = getattr(self.hub, which)
            spec = getattr(self.hub, f"{which}_spec")
            lamp.set_state(state, f"&nbsp;{spec}" if spec else "")
            stats.setText(self._stats(which, dev))
            connected = dev is not None
            button.setText("Disconnect" if connected else "Connect")
            button.setEnabled(not self.hub.pending[which] and not self.hub.locked)
            box.setEnabled(not connected and not self.hub.pending[which])
