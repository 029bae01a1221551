"""capture glove-dump on inputs that are not small files: endless devices, a serial port (pty),
large captures and inputs without a glove frame (issue 14, "Bad input found")."""
from __future__ import annotations

import json
import os
import resource
import subprocess

import numpy as np
import pytest

from helpers import CAPTURE, REPO, assert_one_line_error, run_capture
from drivers.glove_codec import encode_frames

# An address-space limit far below what reading the input whole would take: the interpreter with
# numpy needs a few hundred MiB of address space, the old glove-dump needed >= the input size.
AS_LIMIT = 1 << 30


def _limited_capture(*args, as_limit: int = AS_LIMIT, timeout: float = 120):
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (as_limit, as_limit))

    return subprocess.run(CAPTURE + [str(a) for a in args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, preexec_fn=limit)


def test_dev_zero_with_a_size_bound_streams_in_bounded_memory():
    # 1.5 GiB of zeros under a 1 GiB address-space limit: only a streaming reader finishes.
    proc = _limited_capture("glove-dump", "/dev/zero", "--max-bytes", 3 << 29, "--json")
    assert_one_line_error(proc)
    assert "no glove frame found" in proc.stderr and "MemoryError" not in proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["bytes"] == 3 << 29 and doc["frames"] == 0 and doc["bytes_skipped"] == 3 << 29


def test_dev_zero_without_a_bound_gives_up_instead_of_reading_forever():
    proc = _limited_capture("glove-dump", "/dev/zero")
    assert_one_line_error(proc)
    assert "no glove frame found in the first" in proc.stderr


def test_large_capture_decodes_in_bounded_memory(tmp_path):
    # A 69 MB capture under an address-space limit that leaves only 48 MiB above what the
    # interpreter itself needs: reading the file whole (the old way) runs out of memory.
    base = _baseline_vm()
    raw = np.random.default_rng(0).integers(0, 4096, (2000, 24, 48)).astype(np.uint16)
    block = encode_frames(raw, "little")
    p = tmp_path / "big.bin"
    with open(p, "wb") as f:
        for _ in range(15):
            f.write(block)                       # 15 x 2000 frames = 69 MB
    out = tmp_path / "raw.npy"
    proc = _limited_capture("glove-dump", p, "--json", "--npy", out,
                            as_limit=base + (48 << 20))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["frames"] == 30000 and doc["bytes_skipped"] == 0
    arr = np.load(out, mmap_mode="r")
    assert arr.shape == (30000, 24, 48) and arr.dtype == np.uint16
    np.testing.assert_array_equal(arr[-2000:], raw)
    np.testing.assert_array_equal(arr[:2000], raw)


def _baseline_vm() -> int:
    """Peak address space of `capture glove-dump` on a tiny capture (the interpreter + numpy)."""
    code = ("import resource, sys, runpy; sys.argv=['capture','glove-dump','/dev/null'];\n"
            "from capture.cli import main\n"
            "import capture.commands.glove_dump, drivers.glove_codec, numpy\n"
            "print(open('/proc/self/status').read())")
    out = subprocess.run([CAPTURE[0], "-c", code], capture_output=True, text=True, cwd=REPO,
                         timeout=60).stdout
    kb = next(int(l.split()[1]) for l in out.splitlines() if l.startswith("VmPeak:"))
    return kb * 1024


def test_serial_port_with_seconds(virtual_glove):
    proc = run_capture("glove-dump", virtual_glove.path, "--seconds", 2, "--json", timeout=60)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["frames"] >= 10 and doc["byte_order"] == "little"
    assert doc["checksum_errors"] == 0


def test_serial_port_without_seconds_is_refused_instead_of_blocking(virtual_glove):
    proc = run_capture("glove-dump", virtual_glove.path, timeout=30)
    assert_one_line_error(proc)
    assert "--seconds" in proc.stderr


def test_silent_serial_port_says_nothing_arrived():
    master, slave = os.openpty()
    try:
        proc = run_capture("glove-dump", os.ttyname(slave), "--seconds", 0.5, timeout=30)
    finally:
        os.close(slave)
        os.close(master)
    assert_one_line_error(proc)
    assert "no bytes received" in proc.stderr


@pytest.mark.parametrize("flag", ["json", "text"])
def test_non_glove_file_exits_non_zero_with_one_line(tmp_path, flag):
    p = tmp_path / "noise.bin"
    p.write_bytes(np.random.default_rng(1).integers(0, 256, 10000, dtype=np.uint8).tobytes())
    args = ["glove-dump", p] + (["--json"] if flag == "json" else [])
    proc = run_capture(*args)
    assert_one_line_error(proc)
    assert "no glove frame found" in proc.stderr and "noise.bin" in proc.stderr
    if flag == "json":        # the counts still come out, on stdout
        doc = json.loads(proc.stdout)
        assert doc["frames"] == 0 and doc["bytes_skipped"] == 10000


def test_pipe_input(tmp_path):
    raw = np.random.default_rng(2).integers(0, 4096, (7, 24, 48)).astype(np.uint16)
    data = b"boot\r\n" + encode_frames(raw, "big")
    proc = subprocess.run(CAPTURE + ["glove-dump", "/dev/stdin", "--json"], input=data,
                          capture_output=True, cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["frames"] == 7 and doc["byte_order"] == "big" and doc["bytes_skipped"] == 6


@pytest.mark.parametrize("bad", [["--seconds", "nan"], ["--seconds", "inf"], ["--seconds", "0"],
                                 ["--max-bytes", "0"], ["--baud", "0"], ["--baud", "nan"]])
def test_numeric_options_refused(tmp_path, bad):
    p = tmp_path / "x.bin"
    p.write_bytes(encode_frames(np.zeros((1, 24, 48), np.uint16)))
    proc = run_capture("glove-dump", p, *bad)
    assert_one_line_error(proc)
    assert proc.returncode == 2 and bad[0] in proc.stderr and "expected" in proc.stderr


@pytest.mark.parametrize("case", ["no-dir", "is-dir"])
def test_npy_output_checked_before_reading_a_port(virtual_glove, tmp_path, case):
    out = tmp_path / "missing" / "raw.npy" if case == "no-dir" else tmp_path
    proc = run_capture("glove-dump", virtual_glove.path, "--seconds", 30, "--npy", out,
                       timeout=20)      # refused at once, not after 30 s of reading
    assert_one_line_error(proc)
    assert "--npy" in proc.stderr


def test_interrupt_while_reading_a_port_prints_what_was_read(virtual_glove):
    import signal
    import time

    # SIGINT at its default in the child: a shell starts background jobs with it ignored, and
    # Python then installs no KeyboardInterrupt handler (the test would hang, not fail)
    p = subprocess.Popen(CAPTURE + ["glove-dump", virtual_glove.path, "--seconds", "60",
                                    "--json"],
                         cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        # interrupt once it has the port open (its fds name the pty) and frames came in
        end = time.monotonic() + 60
        while time.monotonic() < end and not _has_open(p.pid, virtual_glove.path):
            time.sleep(0.05)
        assert _has_open(p.pid, virtual_glove.path)
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    doc = json.loads(out)
    assert doc["frames"] > 0


def _has_open(pid: int, path: str) -> bool:
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return False
    for fd in fds:
        try:
            if os.readlink(f"/proc/{pid}/fd/{fd}") == path:
                return True
        except OSError:
            pass
    return False


def test_a_port_another_program_has_open_is_busy(virtual_glove):
    import serial

    holder = serial.Serial(virtual_glove.path, exclusive=True)
    try:
        proc = run_capture("glove-dump", virtual_glove.path, "--seconds", 1, timeout=30)
    finally:
        holder.close()
    assert_one_line_error(proc)
    assert "busy" in proc.stderr
