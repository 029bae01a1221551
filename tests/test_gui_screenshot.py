"""`capture gui --screenshot` in real subprocesses: offscreen (2-D fallback) and under Xvfb
(the OpenGL 3-D view), plus the command's bad-input paths."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

import PySide6  # noqa: E402,F401  (a declared dependency: a broken install must fail, not skip)

pytestmark = pytest.mark.gui
REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _capture(args, env=None, timeout=90):
    return subprocess.run([sys.executable, "-m", "capture", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_screenshot_offscreen_demo(tmp_path):
    out = tmp_path / "shot.png"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    p = _capture(["gui", "--demo", "--screenshot", str(out), "--after", "1",
                  "--sessions", str(tmp_path)], env=env)
    assert p.returncode == 0, p.stderr
    assert out.exists() and _png_size(out) == (1480, 900)
    assert "2-D projection" in p.stdout


def test_screenshot_with_an_absent_device_exits_1_and_says_why(tmp_path):
    """The picture is still saved, but it does not show what was asked for: exit 1, one line
    naming the device and the app's reason (without --screenshot the app itself reports it)."""
    out = tmp_path / "shot.png"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    p = _capture(["gui", "--glove", "/dev/ttyNOPE9", "--screenshot", str(out), "--after", "0.2",
                  "--sessions", str(tmp_path)], env=env)
    assert p.returncode == 1, p.stdout + p.stderr
    lines = [ln for ln in p.stderr.splitlines() if "capture gui: error" in ln]
    assert len(lines) == 1 and "requested glove did not connect" in lines[0] and "ttyNOPE9" in lines[0]
    assert "Traceback" not in p.stderr and out.exists()


def test_screenshot_without_display_falls_back_to_offscreen(tmp_path):
    out = tmp_path / "shot.png"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    p = _capture(["gui", "--screenshot", str(out), "--after", "0.2", "--sessions", str(tmp_path)], env=env)
    assert p.returncode == 0, p.stderr
    assert _png_size(out) == (1480, 900)


@pytest.fixture
def xvfb_display():
    """A private Xvfb server; skips when Xvfb is not installed (`make syslibs` installs it)."""
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb is not installed (run `make syslibs`): cannot test the OpenGL view")
    for n in range(151, 181):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            break
    else:
        pytest.skip("no free X display number for Xvfb")
    proc = subprocess.Popen([exe, f":{n}", "-screen", "0", "1600x1000x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 10
    while not Path(f"/tmp/.X11-unix/X{n}").exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.skip("Xvfb did not start")
        time.sleep(0.05)
    try:
        yield f":{n}"
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_screenshot_with_opengl_under_xvfb(tmp_path, xvfb_display):
    out = tmp_path / "gl.png"
    env = {k: v for k, v in os.environ.items() if k != "QT_QPA_PLATFORM"}
    env["DISPLAY"] = xvfb_display
    p = _capture(["gui", "--demo", "--screenshot", str(out), "--after", "1.5",
                  "--sessions", str(tmp_path)], env=env)
    if p.returncode == 0 and "2-D projection" in p.stdout:
        pytest.skip("no OpenGL context under Xvfb on this machine (Mesa missing?)")
    assert p.returncode == 0, p.stderr
    assert "3-D view: OpenGL" in p.stdout
    assert _png_size(out) == (1480, 900)
    # The 3-D view's area of the window is not blank: the GL framebuffer was captured.
    from PySide6 import QtGui

    img = QtGui.QImage(str(out))
    colors = {img.pixel(x, y) for x in range(1050, 1450, 7) for y in range(150, 800, 7)}
    assert len(colors) > 20


@pytest.mark.parametrize("args, needle", [
    (["--screenshot", "out.jpg"], ".png"),
    (["--fps", "500"], "--fps"),
    (["--after", "-1", "--screenshot", "x.png"], "--after"),
    (["--glove", "bogus://x", "--screenshot", "x.png"], "--glove: unknown glove 'bogus://x'"),
    (["--camera", "bogus", "--screenshot", "x.png"], "--camera: unknown camera 'bogus'"),
    (["--sessions", "README.md", "--screenshot", "x.png"], "a file, not a folder of sessions"),
])
def test_bad_arguments_are_one_line_errors(tmp_path, args, needle):
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    p = _capture(["gui", *args], env=env, timeout=30)
    assert p.returncode != 0
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr


def test_no_display_without_screenshot_is_a_clear_error(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    p = _capture(["gui"], env=env, timeout=30)
    assert p.returncode != 0
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "no display" in lines[0]


def test_unwritable_screenshot_path_fails(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the screenshot's folder should be")
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    p = _capture(["gui", "--screenshot", str(blocker / "x.png"), "--after", "0.1",
                  "--sessions", str(tmp_path)], env=env)
    assert p.returncode != 0 and "screenshot" in p.stderr
    assert not (blocker / "x.png").exists()
