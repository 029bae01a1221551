"""QApplication set-up and the entry point of `capture gui`.

``main(argv)`` parses the same options as the CLI command; ``run_app(...)`` builds the
application and the main window, optionally starts the demo devices, and with ``screenshot``
saves the window after ``after`` seconds of live data and exits.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

DARK_STYLE = """
QWidget { font-size: 10pt; }
QGroupBox { font-weight: 600; border: 1px solid #3a3f4b; border-radius: 6px; margin-top: 10px; padding-top: 6px; }
QGroupBox::title { subcontrol-origin: margin; left: 8px; padding: 0 4px; color: #c7cbd4; }
QStatusBar QLabel { padding: 0 8px; }
QTabBar::tab { padding: 6px 16px; }
QDockWidget::title { padding: 4px 8px; font-weight: 600; }
"""


SCREENSHOT_WAIT_S = 30.0   # longest wait for the devices' first frames before a screenshot
OFFSCREEN_NOISE = frozenset(f"This plugin does not support {what}" for what in (
    "propagateSizeHints()", "raise()", "lower()", "grabbing the keyboard", "grabbing the mouse",
    "setting window opacity", "setting window masks"))
"""Warnings of Qt's offscreen platform about window-manager features it has none of (sizing
hints, stacking, grabs): every window shown offscreen prints some, and none means anything
for the app. Only these exact texts are dropped, only on that platform."""
_QT_MESSAGES = {"next": None}


class NoDisplayError(RuntimeError):
    """No display to open a window on (and no --screenshot to render offscreen)."""


def needs_offscreen(screenshot: bool) -> bool:
    """True when no display is reachable but a screenshot is wanted: render with Qt's
    offscreen platform instead (no OpenGL there: the 3-D view falls back to 2-D)."""
    if os.environ.get("QT_QPA_PLATFORM"):
        return False
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        if screenshot:
            return True
        raise NoDisplayError("no display (DISPLAY is not set): run `capture gui` on a desktop, "
                             "under xvfb-run, or with --screenshot OUT.png to render offscreen")
    return False


def make_app(argv: list[str] | None = None):
    from PySide6 import QtGui, QtWidgets

    import pyqtgraph as pg

    app = QtWidgets.QApplication.instance()
    if app is None:
        # one OpenGL share group for every 3-D view: pyqtgraph caches shader programs per item
        # class, so unshared contexts would draw with each other's program ids
        from PySide6 import QtCore

        QtCore.QCoreApplication.setAttribute(QtCore.Qt.ApplicationAttribute.AA_ShareOpenGLContexts)
        app = QtWidgets.QApplication(list(argv or [sys.argv[0]]))
    install_message_filter(app)
    app.setApplicationName("ViTaM capture")
    app.setStyle("Fusion")
    pal = QtGui.QPalette()
    C = QtGui.QColor
    R = QtGui.QPalette.ColorRole
    for role, color in ((R.Window, C(32, 34, 40)), (R.WindowText, C(225, 228, 234)),
                        (R.Base, C(24, 26, 31)), (R.AlternateBase, C(38, 41, 48)),
                        (R.ToolTipBase, C(45, 48, 56)), (R.ToolTipText, C(230, 230, 230)),
                        (R.Text, C(225, 228, 234)), (R.Button, C(48, 52, 61)),
                        (R.ButtonText, C(225, 228, 234)), (R.Highlight, C(70, 110, 200)),
                        (R.HighlightedText, C(255, 255, 255)), (R.PlaceholderText, C(130, 135, 145))):
        pal.setColor(role, color)
    pal.setColor(QtGui.QPalette.ColorGroup.Disabled, R.Text, C(120, 124, 132))
    pal.setColor(QtGui.QPalette.ColorGroup.Disabled, R.ButtonText, C(120, 124, 132))
    app.setPalette(pal)
    app.setStyleSheet(DARK_STYLE)
    pg.setConfigOptions(antialias=True, background=(20, 22, 27), foreground=(200, 204, 212),
                        imageAxisOrder="row-major")
    return app


def _qt_message(mode, context, message: str) -> None:
    """Qt's message handler while the app runs offscreen: drops OFFSCREEN_NOISE, passes the
    rest on (to the handler installed before, else to stderr as Qt's own handler writes it)."""
    from PySide6 import QtCore

    if mode == QtCore.QtMsgType.QtWarningMsg and message in OFFSCREEN_NOISE:
        return
    nxt = _QT_MESSAGES["next"]
    if nxt is not None:
        nxt(mode, context, message)
    else:
        sys.stderr.write(QtCore.qFormatLogMessage(mode, context, message) + "\n")


def install_message_filter(app) -> None:
    """Silence the offscreen platform's harmless warnings (OFFSCREEN_NOISE); other platforms
    and every other message are left as they are."""
    from PySide6 import QtCore

    if app.platformName() != "offscreen":
        return
    prev = QtCore.qInstallMessageHandler(_qt_message)
    if prev is not _qt_message:       # not twice in the chain (make_app runs once per window)
        _QT_MESSAGES["next"] = prev


def open_window(*, demo: bool, sessions_dir, glove, camera, refresh_hz: float, size,
                oak_settings, before_show=None):
    """The main window, shown, with the demo devices or the given glove / camera connected.
    ``before_show(win)``: settings to apply before it is shown (e.g. the starting tab)."""
    from .main_window import MainWindow

    win = MainWindow(sessions_dir=sessions_dir, refresh_hz=refresh_hz, oak_settings=oak_settings)
    win.resize(*size)
    if before_show is not None:
        before_show(win)
    win.show()
    if demo:
        win.start_demo(camera_spec=camera)
    else:
        if glove:
            win.devices.set_glove_spec(glove)
            win.hub.connect_glove(glove)
        if camera:
            win.devices.set_camera_spec(camera)
            win.hub.connect_camera(camera)
    return win


def run_app(demo: bool = False, screenshot: str | None = None, after: float = 2.0,
            sessions_dir: str | None = None, glove: str | None = None,
            camera: str | None = None, refresh_hz: float = 30.0, size=(1480, 900),
            oak_settings: dict | None = None) -> int:
    """Run the app. Returns the exit code. With ``screenshot`` the window is saved after
    ``after`` seconds (PNG) and the app quits. ``oak_settings``: OakConfig fields an OAK
    camera is opened with (``capture gui --oak-*``)."""
    if needs_offscreen(bool(screenshot)):
        os.environ["QT_QPA_PLATFORM"] = "offscreen"
    os.environ.setdefault("DEPTHAI_ENABLE_ANALYTICS_COLLECTION", "0")
    app = make_app()

    win = open_window(demo=demo, sessions_dir=sessions_dir, glove=glove, camera=camera,
                      refresh_hz=refresh_hz, size=size, oak_settings=oak_settings)
    result = {"code": 0}
    if screenshot:
        wanted = wanted_devices(demo, glove, camera)
        errors = device_errors(win)
        result = schedule_screenshot(app, win, Path(screenshot), after,
                                     ready=lambda: devices_ready(win, wanted),
                                     check=lambda: devices_connected(win, wanted, errors))
    code = app.exec()
    dispose_window(app, win)
    return result["code"] or int(code or 0)


def dispose_window(app, win) -> None:
    """After the event loop: wait (bounded) for background tasks still running, then destroy
    the window and its widgets while Python is fully alive. Left to PySide's exit clean-up,
    pyqtgraph items are destroyed during interpreter shutdown, whose Python overrides then
    crash it (a segfault after quitting soon after the Reconstruction tab was shown)."""
    import shiboken6
    from PySide6 import QtCore

    from .workers import shutdown_tasks

    shutdown_tasks()
    if shiboken6.isValid(win):
        shiboken6.delete(win)
    app.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete.value)
    app.processEvents()


def wanted_devices(demo: bool, glove: str | None, camera: str | None) -> list[str]:
    """The hub's devices ("glove", "camera") a start with these options connects."""
    return [k for k, spec in (("glove", "emulated" if demo else glove),
                              ("camera", (camera or "synthetic") if demo else camera)) if spec]


def devices_ready(win, wanted: list[str]) -> bool:
    """Every wanted device delivers frames or has failed (none is still connecting)."""
    for k in wanted:
        dev = getattr(win.hub, k)
        if win.hub.pending[k] or (dev is not None and dev.latest() is None):
            return False
    return True


def device_errors(win) -> dict:
    """{"glove"|"camera": the last line of the app's connection error}, kept up to date."""
    errors: dict[str, str] = {}
    win.hub.error.connect(lambda title, text: errors.__setitem__(
        title.lower(), (text.strip().splitlines() or [""])[-1]))
    return errors


def devices_connected(win, wanted: list[str], errors: dict | None = None) -> bool:
    """Every wanted device is connected; else one line on stderr per device that is not (a
    ``--screenshot`` run then exits 1: the picture would not show what was asked for).
    ``errors``: from ``device_errors``, to say why."""
    ok = True
    for k in wanted:
        if getattr(win.hub, k) is None:
            why = (errors or {}).get(k)
            print(f"capture gui: error: the requested {k} did not connect"
                  + (f": {why}" if why else ""), file=sys.stderr)
            ok = False
    return ok


def schedule_screenshot(app, win, out: Path, after: float, *, ready,
                        wait_s: float = SCREENSHOT_WAIT_S, describe=None, check=None) -> dict:
    """Save ``win`` to ``out`` (PNG) ``after`` seconds once ``ready()`` holds (or ``wait_s``
    seconds have passed), print where, close the window and quit ``app``.

    The clock starts at readiness ("after S seconds of live data"), so slow device start-up
    does not eat into S. ``describe()``: text appended to the saved line; ``check()``: called
    just before the shot, returns False when what should be on screen is not (the exit code
    becomes 1, the picture is still saved). Returns the dict whose "code" is the exit code
    (it also holds the timer: keep it until the event loop ends)."""
    from PySide6 import QtCore

    result = {"code": 0}

    def shoot() -> None:
        win.refresh()
        app.processEvents()
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            ok = win.grab_window().save(str(out))
        except Exception as e:  # report, exit non-zero
            print(f"capture gui: error: cannot save screenshot {out}: {e}", file=sys.stderr)
            ok = False
        if not ok:
            print(f"capture gui: error: cannot save screenshot {out}", file=sys.stderr)
            result["code"] = 1
        else:
            mode = "OpenGL" if win.cloud.use_gl else "2-D projection (no OpenGL context)"
            extra = describe() if describe is not None else ""
            print(f"screenshot saved to {out} ({win.width()}x{win.height()}, 3-D view: "
                  f"{mode}{extra})")
        win.close()
        app.quit()

    t_start = time.monotonic()
    state = {"ready_at": None}

    def poll() -> None:
        now = time.monotonic()
        if state["ready_at"] is None and (ready() or now - t_start > wait_s):
            state["ready_at"] = now
        if state["ready_at"] is not None and now - state["ready_at"] >= after:
            poller.stop()
            if check is not None and not check():
                result["code"] = 1
            shoot()

    poller = QtCore.QTimer()
    poller.timeout.connect(poll)
    poller.start(50)
    result["timer"] = poller
    return result


if __name__ == "__main__":      # python -m capture.gui.app: the same as 'capture gui'
    from capture.cli import main

    sys.exit(main(["gui", *sys.argv[1:]]))
