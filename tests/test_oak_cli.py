"""`capture camera-preview` and `capture devices` with OAK cameras: bad paths in a real
subprocess (real depthai, no device), good paths in-process with the fake depthai."""
from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest

from capture.cli import main
from drivers import depthai_adapter as da

sys.path.insert(0, str(Path(__file__).parent))
from helpers.oak_fake import FakeHardware, World, make_fake_dai  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def capture(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "capture", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def test_unknown_device_id_is_one_line_listing_what_was_found():
    r = capture("camera-preview", "--camera", "oak:NOPE", "--seconds", "1")
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "NOPE" in lines[0] and ("none found" in lines[0] or "found:" in lines[0])
    assert "Traceback" not in r.stderr and r.stdout == ""


@pytest.mark.parametrize("args,msg", [
    (["--camera", "webcam"], "unknown camera"),
    (["--seconds", "0"], "--seconds"),
    (["--resolution", "640by400"], "--resolution"),
    (["--resolution", "1000x500"], "not supported"),
    (["--preset", "TURBO"], "preset")])
def test_bad_arguments_are_clear_errors(args, msg):
    r = capture("camera-preview", *args)
    assert r.returncode != 0
    assert msg in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.fixture
def fake_oak(monkeypatch):
    hw = FakeHardware("18443010C1A2B3C4D5")
    fake = make_fake_dai(World(hw))
    monkeypatch.setattr(da, "load_depthai", lambda: fake)
    return hw


def test_preview_prints_rate_gaps_and_cloud(fake_oak, capsys):
    hw = fake_oak
    stop = threading.Event()

    def produce():
        hw.wait_streaming(10)
        k = 0
        while not stop.is_set() and hw.streaming:
            hw.emit(1, skip=2 if k == 3 else 0)     # one 2-frame gap
            k += 1
            stop.wait(0.03)

    t = threading.Thread(target=produce, daemon=True)
    t.start()
    try:
        rc = main(["camera-preview", "--camera", "oak:18443010C1A2B3C4D5", "--seconds", "1.5"])
    finally:
        stop.set()
        t.join(5)
    out = capsys.readouterr().out
    assert rc == 0, out
    last = out.strip().splitlines()[-1]
    assert "Hz" in last and "gaps 2" in last and "cloud 1024/1024 pts" in last
    assert "640x400" in last


def test_preview_with_no_frames_fails(fake_oak, capsys):
    rc = main(["camera-preview", "--seconds", "0.3", "--points", "0"])
    assert rc == 1
    assert "no depth frames" in capsys.readouterr().err


def test_devices_lists_the_oak(fake_oak, capsys):
    assert main(["devices"]) == 0
    out = capsys.readouterr().out
    assert "18443010C1A2B3C4D5" in out and "unbooted" in out
