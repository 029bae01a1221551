"""The glove commands through the real CLI: glove-dump, emulate-glove, glove-monitor, devices."""
from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from helpers import CAPTURE, REPO, assert_one_line_error, run_capture
from drivers.glove_codec import encode_frame, encode_frames


@pytest.fixture
def capture_file(tmp_path):
    rng = np.random.default_rng(0)
    raw = rng.integers(0, 4096, (12, 24, 48)).astype(np.uint16)
    parts = [b"Initializing Wi-Fi\r\n", encode_frame(raw[0], "big")[500:]]   # starts mid-frame
    for r in raw[1:]:
        parts.append(encode_frame(r, "big") + b"\n")
    bad = bytearray(encode_frame(raw[0], "big"))
    bad[100] ^= 1
    parts.append(bytes(bad))
    p = tmp_path / "glove.bin"
    p.write_bytes(b"".join(parts))
    return p, raw[1:]


def test_glove_dump_json_and_npy(capture_file, tmp_path):
    path, raw = capture_file
    out = tmp_path / "raw.npy"
    proc = run_capture("glove-dump", path, "--json", "--npy", out)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["frames"] == 11 and doc["byte_order"] == "big"
    assert doc["checksum_errors"] == 1
    assert doc["bytes_skipped"] == 20 + (2310 - 500) + 11 + 2310
    arr = np.load(out)
    assert arr.shape == (11, 24, 48) and arr.dtype == np.uint16
    np.testing.assert_array_equal(arr, raw)


def test_glove_dump_text_output(capture_file):
    proc = run_capture("glove-dump", capture_file[0])
    assert proc.returncode == 0
    assert "frames          11" in proc.stdout and "big" in proc.stdout


def test_glove_dump_readable_file_without_frames_says_so(tmp_path):
    p = tmp_path / "noise.bin"
    p.write_bytes(np.random.default_rng(1).integers(0, 256, 10000, dtype=np.uint8).tobytes())
    proc = run_capture("glove-dump", p)
    # issue 14: a non-empty input that holds no glove frame is an error (one line, exit != 0)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "no glove frame found" in proc.stdout + proc.stderr
    js = run_capture("glove-dump", p, "--json")
    assert js.returncode != 0
    doc = json.loads(js.stdout)
    assert doc["frames"] == 0 and doc["byte_order"] is None and doc["bytes_skipped"] == 10000


@pytest.mark.parametrize("case", ["missing", "empty", "directory", "hdf5", "npz", "unreadable"])
def test_glove_dump_bad_inputs(tmp_path, case):
    p = tmp_path / "f.bin"
    if case == "empty":
        p.write_bytes(b"")
    elif case == "directory":
        p.mkdir()
    elif case == "hdf5":
        p.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(100))
    elif case == "npz":
        np.savez(tmp_path / "f.npz", a=np.zeros(3))
        p = tmp_path / "f.npz"
    elif case == "unreadable":
        p.write_bytes(encode_frames(np.zeros((1, 24, 48), np.uint16)))
        p.chmod(0)
        if _is_root():
            pytest.skip("root can read any file")
    proc = run_capture("glove-dump", p)
    assert_one_line_error(proc)
    assert str(p.name) in proc.stderr


def _is_root() -> bool:
    import os

    return os.geteuid() == 0


def test_glove_dump_unwritable_npy(capture_file, tmp_path):
    proc = run_capture("glove-dump", capture_file[0], "--npy", tmp_path / "no" / "such" / "x.npy")
    assert_one_line_error(proc)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_emulate_glove_prints_path_streams_and_stops_on_signal(sig):
    from drivers.glove import GloveDevice

    proc = subprocess.Popen(CAPTURE + ["emulate-glove", "--rate", "60", "--byte-order", "big"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), path
        dev = GloveDevice(path).start()
        frames = [dev.read(timeout=5.0) for _ in range(20)]
        dev.close()
        assert dev.byte_order == "big"
        seqs = [f.seq for f in frames]
        assert seqs == list(range(20))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "virtual glove: sent" in err


def test_emulate_glove_duration_and_replay_of_hot_forces(hot_sample_seq):
    from drivers.glove import GloveDevice

    proc = subprocess.Popen(CAPTURE + ["emulate-glove", "--pattern", f"hot:{hot_sample_seq}",
                                       "--duration", "1.5", "--rate", "30"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    path = proc.stdout.readline().strip()
    dev = GloveDevice(path).start()
    frames = []
    try:
        while True:
            frames.append(dev.read(timeout=3.0))
    except Exception:
        pass
    dev.close()
    assert proc.wait(timeout=10) == 0
    assert len(frames) >= 30
    from drivers.glove_convert import default_calibration
    from drivers.hot import HotSequence

    forces = HotSequence(hot_sample_seq).forces()
    cal = default_calibration()
    # Frames replay the sequence through the inverse calibration; later frames carry load.
    f = cal.force(np.stack([fr.raw for fr in frames]))
    assert f[..., :23, :46].max() > 0
    from drivers.hot import FORCE_UNITS_PER_HOT
    expected = cal.raw_from_force(forces * FORCE_UNITS_PER_HOT)    # served as a glove's newtons
    from drivers.glove_patterns import read_stamp

    i = int(read_stamp(frames[5].raw)) % len(forces)
    got = frames[5].raw.copy()
    got[23, 46:] = 0
    exp = expected[i].copy()
    from drivers.glove_layout import default_layout

    exp[~default_layout().connected] = 0
    exp[23, 46:] = 0
    np.testing.assert_array_equal(got, exp)


@pytest.mark.parametrize("args,msg", [
    (["--rate", "0"], "rate"),
    (["--faults", "noise,gremlins"], "gremlins"),
    (["--pattern", "zigzag"], "zigzag"),
    (["--pattern", "hot:/no/such/dir"], "/no/such/dir"),
    (["--duration", "-1"], "duration"),
])
def test_emulate_glove_bad_arguments(args, msg):
    proc = run_capture("emulate-glove", *args, timeout=20)
    assert_one_line_error(proc)
    assert msg in proc.stderr


def test_glove_monitor_on_the_virtual_glove():
    proc = run_capture("glove-monitor", "emulated", "--seconds", "2.2", timeout=30)
    assert proc.returncode == 0, proc.stderr
    lines = [l for l in proc.stdout.splitlines() if "Hz" in l]
    assert len(lines) >= 2
    rate = float(lines[-1].split("Hz")[0].split()[-1])
    assert 30 < rate < 50


def test_glove_monitor_missing_port():
    proc = run_capture("glove-monitor", "/dev/ttyNOPE", "--seconds", "1")
    assert_one_line_error(proc)
    assert "/dev/ttyNOPE" in proc.stderr


def test_devices_json():
    proc = run_capture("devices", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert isinstance(doc["serial"], list) and isinstance(doc["cameras"], list)


def test_help_is_useful():
    proc = run_capture("--help")
    assert proc.returncode == 0
    for cmd in ("glove-dump", "emulate-glove", "glove-monitor", "devices"):
        assert cmd in proc.stdout
    sub = run_capture("glove-dump", "--help")
    assert "--npy" in sub.stdout and "--json" in sub.stdout


def test_unknown_command_and_bad_option_exit_nonzero():
    assert run_capture("frobnicate").returncode == 2
    assert run_capture("glove-dump").returncode == 2


def test_glove_dump_does_not_import_torch_or_qt(capture_file):
    code = ("import sys; from capture.cli import main; rc = main(['glove-dump', sys.argv[1], '--json']);"
            "heavy = [m for m in ('torch', 'PySide6', 'open3d', 'depthai', 'pyqtgraph') if m in sys.modules];"
            "print('HEAVY', heavy); sys.exit(rc)")
    proc = subprocess.run([sys.executable, "-c", code, str(capture_file[0])], capture_output=True,
                          text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "HEAVY []" in proc.stdout


def test_verbose_shows_device_lifecycle_lines_on_stderr():
    quiet = run_capture("glove-monitor", "emulated", "--seconds", "1.2", timeout=30)
    assert quiet.returncode == 0, quiet.stderr
    assert "INFO" not in quiet.stderr                 # default WARNING: output unchanged
    proc = run_capture("-v", "glove-monitor", "emulated", "--seconds", "1.2", timeout=30)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert any(l.startswith("capture: INFO drivers.glove: glove(emulated /dev/")
               and l.endswith(": open") for l in lines), proc.stderr
    assert any(": closed (frames " in l for l in lines), proc.stderr
    assert proc.stdout.count("Hz") == quiet.stdout.count("Hz")   # stdout untouched
    debug = run_capture("--log-level", "debug", "camera-preview", "--camera", "synthetic:20",
                        "--seconds", "1.1", "--points", "0", timeout=30)
    assert debug.returncode == 0, debug.stderr
    assert "capture: INFO drivers.replay: synthetic(20 fps): open" in debug.stderr


def test_bad_log_level_is_a_usage_error():
    proc = run_capture("--log-level", "chatty", "devices")
    assert proc.returncode == 2 and "--log-level" in proc.stderr


def test_a_lost_glove_is_a_warning_line_and_an_error_line(tmp_path):
    """Default level: a device loss shows one WARNING record and the command's error."""
    code = (
        "import sys, threading, time;"
        "from drivers.virtual_glove import VirtualGlove;"
        "from capture.cli import main;"
        "vg = VirtualGlove(rate_hz=40.0); path = vg.start();"
        "threading.Timer(1.0, vg.stop).start();"
        "sys.exit(main(['glove-monitor', path, '--seconds', '5']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=REPO, timeout=60)
    assert_one_line_error(proc)
    first, last = proc.stderr.strip().splitlines()
    assert first.startswith("capture: WARNING drivers.glove: glove(/dev/") and ": lost: " in first
    assert last.startswith("capture glove-monitor: error:") and "lost" in last


def test_glove_monitor_shows_lost_frames_and_stalls_and_checks_its_numbers():
    proc = run_capture("glove-monitor", "emulated", "--seconds", "1.2", timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert " lost 0" in proc.stdout and "stalls 0" in proc.stdout, proc.stdout
    for bad in (["--stall-timeout", "nan"], ["--stall-timeout", "-1"], ["--top", "0"]):
        assert_one_line_error(run_capture("glove-monitor", "emulated", "--seconds", "1", *bad))
    for bad in (["--corrupt-fraction", "2"], ["--corrupt-fraction", "nan"], ["--rate", "inf"]):
        assert_one_line_error(run_capture("emulate-glove", "--duration", "0.2", *bad))
