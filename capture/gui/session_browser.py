"""Session browser and playback.

``SessionBrowser`` lists the session files in a folder with their summary (the reader's
``Session.summary()``, read in a background task). Opening one makes a ``PlaybackSource``: the
views then pull the frames at the playback position instead of the live devices, and the
``PlaybackBar`` (timeline slider, play/pause, speed, frame steps) moves that position.

Playback time: seconds from the session's first frame, on the camera clock (glove times mapped
with the session's stored time offset, as the reader's pairs use them). At position p each view
shows the latest frame of its stream at or before p (the first frame before the stream starts),
i.e. what a live view would have shown at that moment.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np
from PySide6 import QtCore, QtWidgets

from drivers.errors import first_line
from recon.hand import builtin_faces
from sessions.reader import Session

from .workers import FrameSource, ViewFrame, run_in_background

SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 4.0)
SESSION_GLOBS = ("*.h5", "*.hdf5", "*.h5.partial")
INTERRUPTED = "interrupted (repair with 'capture validate --repair')"
"""State shown for a ``.partial`` left "recording" by a recorder that was killed."""


def list_sessions(folder: str | Path, results_dir: str | Path | None = None) -> list[dict]:
    """Summary of each session file in ``folder`` (newest first). Unreadable files are listed
    with an ``error`` entry instead of a summary. ``results_dir``: where the Reconstruction tab
    writes its results (``reconstruction_state``)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    files = sorted({p for g in SESSION_GLOBS for p in folder.glob(g)
                    if not p.name.endswith(RECON_SUFFIXES)},
                   key=lambda p: p.stat().st_mtime, reverse=True)
    out = []
    for p in files:
        try:
            with Session(p) as s:
                d = s.summary()
        except Exception as e:
            d = {"path": str(p), "error": first_line(e)}
        d["reconstruction"] = reconstruction_state(p, results_dir)
        out.append(d)
    return out


RECON_SUFFIXES = (".recon.h5", ".recon.h5.tmp")
"""Reconstruction results (sessions.reconstruction) beside the sessions: not sessions."""


def reconstruction_state(session_path: str | Path, results_dir: str | Path | None = None) -> str:
    """"-" (none), "complete (N)", "partial (N)" or "unreadable" for a session's ``S.recon.h5``:
    the one in ``results_dir`` when there is one there (the Reconstruction tab's output folder),
    else the one beside the session (as the tab's Open finds them)."""
    from sessions.reconstruction import find_result, open_reconstruction

    rp = find_result(session_path, results_dir)
    if not rp.exists():
        return "-"
    try:
        with open_reconstruction(rp) as r:
            return f"{r.status} ({r.frames})"
    except Exception:
        return "unreadable"


class PlaybackSource(FrameSource):
    """Frames of an open session at a playback position (seconds)."""

    def __init__(self, session) -> None:
        self.session = session
        self.path = Path(session.path)
        g, c = session.glove, session.camera
        self.glove_t = session.mapped_glove_times() if g is not None and len(g) else np.zeros(0, np.int64)
        self.camera_t = c.t_host_ns.astype(np.int64) if c is not None and len(c) else np.zeros(0, np.int64)
        starts = [t[0] for t in (self.glove_t, self.camera_t) if len(t)]
        ends = [t[-1] for t in (self.glove_t, self.camera_t) if len(t)]
        if not starts:
            raise ValueError(f"{self.path.name} holds no frames to play back")
        self.t0_ns = int(min(starts))
        self.duration_s = (int(max(ends)) - self.t0_ns) / 1e9
        try:
            self.calibration = g.calibration if g is not None else None
        except Exception:
            self.calibration = None
        self.meshes_fn = session_meshes(session)
        self.position_s = 0.0
        self.speed = 1.0
        self.playing = False
        self._play_wall = 0.0
        self._play_pos = 0.0
        self._cache: dict = {}

    # ---- transport ---------------------------------------------------------------------------
    def seek(self, position_s: float) -> None:
        self.position_s = float(min(max(position_s, 0.0), self.duration_s))
        self._play_wall, self._play_pos = time.monotonic(), self.position_s

    def play(self) -> None:
        if self.position_s >= self.duration_s:
            self.seek(0.0)
        self.playing = True
        self._play_wall, self._play_pos = time.monotonic(), self.position_s

    def pause(self) -> None:
        self._advance()
        self.playing = False

    def set_speed(self, speed: float) -> None:
        self._advance()
        self.speed = float(speed)
        self._play_wall, self._play_pos = time.monotonic(), self.position_s

    def _advance(self) -> None:
        if self.playing:
            p = self._play_pos + (time.monotonic() - self._play_wall) * self.speed
            if p >= self.duration_s:
                p, self.playing = self.duration_s, False
            self.position_s = p

    # ---- frames --------------------------------------------------------------------------------
    def index_at(self, times: np.ndarray, position_s: float) -> int | None:
        """Latest frame at or before ``position_s`` (0 before the stream starts)."""
        if not len(times):
            return None
        t = self.t0_ns + int(round(position_s * 1e9))
        i = int(np.searchsorted(times, t, side="right")) - 1
        return max(i, 0)

    def step_times(self) -> np.ndarray:
        """The frames the |<-/->| buttons step through: the glove's, the camera's in a
        camera-only session."""
        return self.glove_t if len(self.glove_t) else self.camera_t

    def step(self, n: int) -> int | None:
        """Move ``n`` frames of ``step_times()`` from the position, landing exactly on that
        frame's time (by index: no rounding to the slider's unit). Returns the new index."""
        times = self.step_times()
        if not len(times):
            return None
        t = self.t0_ns + int(round(self.position_s * 1e9))
        i = int(np.searchsorted(times, t, side="right")) - 1   # -1: before the first frame
        j = min(max(i + int(n), 0), len(times) - 1)
        self.seek((int(times[j]) - self.t0_ns) / 1e9)
        return j

    def glove_index(self, position_s: float | None = None) -> int | None:
        return self.index_at(self.glove_t, self.position_s if position_s is None else position_s)

    def camera_index(self, position_s: float | None = None) -> int | None:
        return self.index_at(self.camera_t, self.position_s if position_s is None else position_s)

    def snapshot(self) -> ViewFrame:
        self._advance()
        vf = ViewFrame(t_s=self.position_s, label=f"playback {self.position_s:.2f} s")
        gi = self.glove_index()
        if gi is not None:
            key = ("glove", gi)
            if self._cache.get("glove_key") != key:
                self._cache["glove"] = self.session.glove.raw(gi)
                self._cache["glove_key"] = key
            vf.raw, vf.glove_key = self._cache["glove"], ("play", id(self), gi)
            vf.t_s = (int(self.glove_t[gi]) - self.t0_ns) / 1e9
        ci = self.camera_index()
        if ci is not None:
            key = ("camera", ci)
            if self._cache.get("camera_key") != key:
                self._cache["camera"] = self.session.camera.frame(ci)
                self._cache["camera_key"] = key
            vf.camera, vf.camera_key = self._cache["camera"], ("play", id(self), ci)
            if self.meshes_fn is not None:
                vf.meshes = self.meshes_fn(ci)
        vf.extra = {"glove_index": gi, "camera_index": ci}
        return vf

    def close(self) -> None:
        self.session.close()


MeshFn = Callable[[int], dict]
"""camera index -> {name: (vertices (V, 3) float32, faces (F, 3) int32)} for the 3-D view."""


def ground_truth_meshes(session) -> MeshFn | None:
    """Meshes of an imported HOT sequence's ground truth (``Session.ground_truth_meshes``): the
    object mesh, and the hand skin when the stored hand vertices are the built-in model's
    (simulator output; HOT stores no hand faces, so another hand model's vertices are not
    drawn). None when the session holds no ground truth."""
    if not session.has_ground_truth:
        return None
    hand_faces = np.asarray(builtin_faces(), np.int32)
    n_hand = int(hand_faces.max()) + 1

    def meshes(ci: int) -> dict:
        out = {}
        for name, (v, f) in session.ground_truth_meshes(ci).items():
            if name == "hand" and f is None:
                if v.shape[0] != n_hand:
                    continue
                f = hand_faces
            out[name] = (np.asarray(v, np.float32), np.asarray(f, np.int32))
        return out

    return meshes


def reconstruction_meshes(session) -> MeshFn | None:
    """Meshes of the session's reconstruction (``S.recon.h5`` beside it, checked to belong to
    this recording): the refined hand and the object of the result frame made from each camera
    frame, in the camera frame. None without a result; camera frames it did not reconstruct
    draw no reconstruction."""
    from sessions.reconstruction import open_reconstruction, result_path

    from .recon_jobs import apply, display_transform_for

    rp = result_path(session.path)
    if not rp.exists():
        return None
    try:
        r = open_reconstruction(rp)
    except Exception:
        return None
    try:
        r.check_source(session.path)
        T = display_transform_for(session, r.frame)
        index = {int(c): i for i, c in enumerate(r.camera_index)}
        faces = np.asarray(r.hand_faces, np.int32)
    except Exception:
        r.close()
        return None

    def meshes(ci: int) -> dict:
        i = index.get(int(ci))
        if i is None:
            return {}
        out = {"hand": (apply(T, r.hand(i).vertices), faces)}
        v, f = r.object_mesh(i)
        if len(v) and len(f):
            out["object"] = (apply(T, v), np.asarray(f, np.int32))
        return out

    meshes.result = r          # kept open while the playback uses it
    return meshes


MESH_SOURCES: tuple[Callable[[object], MeshFn | None], ...] = (reconstruction_meshes,
                                                               ground_truth_meshes)
"""Where playback finds meshes, in order of preference: each takes an open session and returns
a ``MeshFn`` or None (per mesh name the first source that has it wins: a reconstruction's hand
and object before the ground truth's)."""


def session_meshes(session) -> MeshFn | None:
    """A function camera index -> {"hand": (V, F), "object": (V, F)} combining every source in
    ``MESH_SOURCES`` (per mesh name the first source that has it wins), or None when no source
    has meshes for this session."""
    fns = [fn for fn in (src(session) for src in MESH_SOURCES) if fn is not None]
    if not fns:
        return None
    if len(fns) == 1:
        return fns[0]

    def meshes(ci: int) -> dict:
        out: dict = {}
        for fn in fns:
            for name, mesh in fn(ci).items():
                out.setdefault(name, mesh)
        return out

    return meshes


def _fmt_time(s: float) -> str:
    m, sec = divmod(max(s, 0.0), 60)
    return f"{int(m):02d}:{sec:05.2f}"


class PlaybackBar(QtWidgets.QWidget):
    """Timeline under the views while a session is open."""

    live_requested = QtCore.Signal()
    SLIDER_STEPS_PER_S = 1000   # slider unit: 1 ms

    def __init__(self, window) -> None:
        super().__init__()
        self.window = window
        self.source: PlaybackSource | None = None
        self.play_button = QtWidgets.QPushButton("\u25b6 Play")
        self.play_button.setCheckable(True)
        self.play_button.toggled.connect(self._play_toggled)
        self.prev_button = QtWidgets.QToolButton(text="\u25c0|")
        self.prev_button.setToolTip("Previous glove frame (camera frame without a glove)")
        self.prev_button.clicked.connect(lambda: self.step(-1))
        self.next_button = QtWidgets.QToolButton(text="|\u25b6")
        self.next_button.setToolTip("Next glove frame (camera frame without a glove)")
        self.next_button.clicked.connect(lambda: self.step(+1))
        self.slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
        self.slider.setRange(0, 0)
        self.slider.valueChanged.connect(self._slider_moved)
        self.time_label = QtWidgets.QLabel("00:00.00 / 00:00.00")
        self.time_label.setMinimumWidth(150)
        self.speed_box = QtWidgets.QComboBox()
        self.speed_box.setEditable(True)
        for s in SPEEDS:
            self.speed_box.addItem(f"{s:g}x" + ("  (real time)" if s == 1.0 else ""), s)
        self.speed_box.setCurrentIndex(SPEEDS.index(1.0))
        self.speed_box.setToolTip("Playback speed (pick one or type a factor, e.g. 0.3)")
        self.speed_box.currentTextChanged.connect(self._speed_changed)
        self.frame_label = QtWidgets.QLabel("")
        self.frame_label.setStyleSheet("color:#9aa0aa")
        self.live_button = QtWidgets.QPushButton("Back to live")
        self.live_button.clicked.connect(self.live_requested)
        lay = QtWidgets.QHBoxLayout(self)
        lay.setContentsMargins(6, 2, 6, 2)
        for w in (self.prev_button, self.play_button, self.next_button):
            lay.addWidget(w)
        lay.addWidget(self.slider, 1)
        lay.addWidget(self.time_label)
        lay.addWidget(QtWidgets.QLabel("speed"))
        lay.addWidget(self.speed_box)
        lay.addWidget(self.frame_label)
        lay.addWidget(self.live_button)

    def open(self, path: str, on_open) -> None:
        def work(task):
            s = Session(path)
            try:
                return PlaybackSource(s)
            except BaseException:
                s.close()
                raise

        def done(src: PlaybackSource) -> None:
            self.close_source()
            self.source = src
            self.slider.blockSignals(True)
            self.slider.setRange(0, int(round(src.duration_s * self.SLIDER_STEPS_PER_S)))
            self.slider.setValue(0)
            self.slider.blockSignals(False)
            self._speed_changed(self.speed_box.currentText())
            on_open(src)
            self.sync_from_source()

        def failed(msg: str) -> None:
            self.window.show_error("Playback", f"Cannot open {path}:\n{msg}")

        run_in_background(work, done, failed, name="open-session")

    def close_source(self) -> None:
        src, self.source = self.source, None
        self.play_button.setChecked(False)
        if src is not None:
            src.close()

    # ---- controls ----------------------------------------------------------------------------
    def _play_toggled(self, on: bool) -> None:
        self.play_button.setText("|| Pause" if on else "\u25b6 Play")
        if self.source is None:
            return
        if on:
            self.source.play()
        else:
            self.source.pause()

    def _speed_changed(self, text: str) -> None:
        try:
            speed = float(text.split("x")[0].strip())
        except ValueError:
            return
        if speed > 0 and self.source is not None:
            self.source.set_speed(speed)

    def _slider_moved(self, value: int) -> None:
        if self.source is not None:
            self.source.seek(value / self.SLIDER_STEPS_PER_S)
            self.window.refresh()

    def seek(self, position_s: float) -> None:
        """Move the slider (as a user drag would)."""
        self.slider.setValue(int(round(position_s * self.SLIDER_STEPS_PER_S)))

    def step(self, n: int) -> None:
        """``n`` frames on (glove frames; camera frames in a camera-only session). The source
        moves by frame index and the slider only follows: seeking through its 1 ms unit would
        round the target below the frame's time and find the previous frame again."""
        src = self.source
        if src is None or src.step(n) is None:
            return
        self.window.refresh()
        self.sync_from_source()

    def sync_from_source(self) -> None:
        """Called after each view refresh: move the slider with the playing position."""
        src = self.source
        if src is None:
            return
        self.slider.blockSignals(True)
        self.slider.setValue(int(round(src.position_s * self.SLIDER_STEPS_PER_S)))
        self.slider.blockSignals(False)
        if not src.playing and self.play_button.isChecked():
            self.play_button.setChecked(False)
        self.time_label.setText(f"{_fmt_time(src.position_s)} / {_fmt_time(src.duration_s)}")
        gi, ci = src.glove_index(), src.camera_index()
        self.frame_label.setText(f"glove #{gi if gi is not None else '-'}  camera #{ci if ci is not None else '-'}")


class SessionBrowser(QtWidgets.QWidget):
    """Folder picker + table of sessions; double-click or "Open" plays one back."""

    open_requested = QtCore.Signal(str)
    error = QtCore.Signal(str, str)
    reconstruct_requested = QtCore.Signal(list)
    open_reconstruction_requested = QtCore.Signal(str)
    COLUMNS = ("Session", "State", "Duration", "Glove", "Camera", "Subject", "Object", "Task",
               "Size", "Created (UTC)", "Reconstruction")

    def __init__(self, folder: str | Path) -> None:
        super().__init__()
        self.folder = QtWidgets.QLineEdit(str(folder))
        self.folder.returnPressed.connect(self.refresh)
        browse = QtWidgets.QPushButton("Folder\u2026")
        browse.clicked.connect(self._browse)
        refresh = QtWidgets.QPushButton("Refresh")
        refresh.clicked.connect(self.refresh)
        self.open_button = QtWidgets.QPushButton("Open for playback")
        self.open_button.clicked.connect(self._open_selected)
        self.open_file_button = QtWidgets.QPushButton("Open file\u2026")
        self.open_file_button.clicked.connect(self._open_file)
        self.table = QtWidgets.QTreeWidget()
        self.table.setHeaderLabels(self.COLUMNS)
        self.table.setRootIsDecorated(False)
        self.table.setAlternatingRowColors(True)
        self.table.setSortingEnabled(False)
        self.table.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.ExtendedSelection)
        self.reconstruct_button = QtWidgets.QPushButton("Reconstruct")
        self.reconstruct_button.setToolTip("Reconstruct the selected session(s) in a background "
                                           "process (the Reconstruction tab shows the progress)")
        self.reconstruct_button.clicked.connect(self._reconstruct_selected)
        self.open_recon_button = QtWidgets.QPushButton("Open reconstruction")
        self.open_recon_button.clicked.connect(self._open_recon_selected)
        self.table.itemDoubleClicked.connect(lambda item, col: self._open_item(item))
        self.table.currentItemChanged.connect(self._show_details)
        self.details = QtWidgets.QPlainTextEdit()
        self.details.setReadOnly(True)
        self.details.setMaximumHeight(180)
        self.status = QtWidgets.QLabel("")
        top = QtWidgets.QHBoxLayout()
        top.addWidget(QtWidgets.QLabel("Folder"))
        top.addWidget(self.folder, 1)
        top.addWidget(browse)
        top.addWidget(refresh)
        bottom = QtWidgets.QHBoxLayout()
        bottom.addWidget(self.status, 1)
        bottom.addWidget(self.open_file_button)
        bottom.addWidget(self.reconstruct_button)
        bottom.addWidget(self.open_recon_button)
        bottom.addWidget(self.open_button)
        lay = QtWidgets.QVBoxLayout(self)
        lay.addLayout(top)
        lay.addWidget(self.table, 1)
        lay.addWidget(self.details)
        lay.addLayout(bottom)
        self.summaries: list[dict] = []
        self._task = None
        self._generation = 0
        self.active_paths = lambda: ()
        """Callable: the session files this app is writing now (their State stays
        "recording"); the main window points it at the recorder."""
        self.results_dir = lambda: None
        """Callable: the folder reconstructions are written to (None: beside the sessions);
        the main window points it at the Reconstruction tab's output folder."""

    def _browse(self) -> None:
        d = QtWidgets.QFileDialog.getExistingDirectory(self, "Session folder", self.folder.text())
        if d:
            self.folder.setText(d)
            self.refresh()

    def _open_file(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Open a session", self.folder.text(),
                                                        "Session files (*.h5 *.hdf5 *.partial);;All files (*)")
        if path:
            self.open_requested.emit(path)

    def refresh(self):
        """List the folder in the background. Each refresh is numbered: a listing that comes
        back after a newer refresh was asked for (another folder, say) is ignored."""
        folder = self.folder.text().strip()
        self._generation += 1
        gen = self._generation
        self.status.setText(f"reading {folder} \u2026")

        # (the result carries its tag: the slot stays a method of this widget, so it runs in
        # the GUI thread)
        try:
            results = self.results_dir()
        except Exception:
            results = None
        self._task = run_in_background(lambda task: (gen, folder, list_sessions(folder, results)),
                                       self._listed, self._list_failed, name="list-sessions")
        return self._task

    def _listed(self, result) -> None:
        gen, folder, summaries = result
        self._fill(summaries, folder, gen)

    def _list_failed(self, msg: str) -> None:
        self.error.emit("Sessions", msg)

    def _state_text(self, d: dict) -> str:
        """The State column: a ``.partial`` still "recording" that this app is not writing was
        interrupted (the recorder was killed) and needs a repair."""
        state = d.get("state", "")
        if state == "recording":
            try:
                active = {Path(p).resolve() for p in (self.active_paths() or ())}
            except Exception:
                active = set()
            if Path(d["path"]).resolve() not in active:
                return INTERRUPTED
        return state

    def _fill(self, summaries: list[dict], folder: str, gen: int) -> None:
        if gen != self._generation:
            return                              # a newer refresh is under way
        self.summaries = summaries
        self.table.clear()
        for d in summaries:
            p = Path(d["path"])
            if "error" in d:
                item = QtWidgets.QTreeWidgetItem([p.name, "unreadable", "", "", "", "", "", "", "", "",
                                                  d.get("reconstruction", "")])
                item.setToolTip(0, d["error"])
                item.setForeground(1, QtCore.Qt.GlobalColor.red)
            else:
                st = d.get("streams", {})
                g, c = st.get("glove", {}), st.get("camera", {})
                meta = d.get("metadata", {}) or {}
                cam = f"{c.get('frames', 0)} {c.get('kind', '')}".strip() if c else "-"
                state = self._state_text(d)
                item = QtWidgets.QTreeWidgetItem([
                    p.name, state, f"{d.get('duration_s', 0.0):.1f} s",
                    str(g.get("frames", "-")) if g else "-", cam, str(meta.get("subject", "")),
                    str(meta.get("object", "")), str(meta.get("task", "")),
                    f"{d.get('file_bytes', 0) / 1e6:.1f} MB", str(d.get("created_utc", ""))[:19],
                    d.get("reconstruction", "")])
                if state == INTERRUPTED:
                    item.setForeground(1, QtCore.Qt.GlobalColor.darkYellow)
                    item.setToolTip(1, "The recording was interrupted (the recorder was killed); "
                                       "`capture validate --repair FILE` recovers its frames")
            item.setData(0, QtCore.Qt.ItemDataRole.UserRole, d)
            self.table.addTopLevelItem(item)
        for i in range(len(self.COLUMNS)):
            self.table.resizeColumnToContents(i)
        self.status.setText(f"{len(summaries)} session(s) in {folder}")

    def _show_details(self, item, _prev=None) -> None:
        if item is None:
            self.details.setPlainText("")
            return
        d = item.data(0, QtCore.Qt.ItemDataRole.UserRole)
        self.details.setPlainText(json.dumps(d, indent=1, default=str))

    def _open_item(self, item) -> None:
        d = item.data(0, QtCore.Qt.ItemDataRole.UserRole) or {}
        if d.get("path"):
            self.open_requested.emit(d["path"])

    def _open_selected(self) -> None:
        item = self.table.currentItem()
        if item is None:
            self.error.emit("Sessions", "Select a session in the list first.")
            return
        self._open_item(item)

    def selected_paths(self) -> list[str]:
        """Paths of the selected readable sessions, in list order."""
        out = []
        for i in range(self.table.topLevelItemCount()):
            item = self.table.topLevelItem(i)
            d = item.data(0, QtCore.Qt.ItemDataRole.UserRole) or {}
            if item.isSelected() and d.get("path") and "error" not in d:
                out.append(d["path"])
        return out

    def _reconstruct_selected(self) -> None:
        paths = self.selected_paths()
        if not paths:
            self.error.emit("Sessions", "Select one or more readable sessions to reconstruct.")
            return
        self.reconstruct_requested.emit(paths)

    def _open_recon_selected(self) -> None:
        item = self.table.currentItem()
        d = {} if item is None else (item.data(0, QtCore.Qt.ItemDataRole.UserRole) or {})
        if not d.get("path"):
            self.error.emit("Sessions", "Select a session in the list first.")
            return
        self.open_reconstruction_requested.emit(d["path"])
