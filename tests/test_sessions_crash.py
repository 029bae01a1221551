"""Crash safety with a real recorder process: SIGKILL, and a full disk (size-limited file)."""
from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import time

import numpy as np
import pytest

from helpers import CAPTURE, REPO, run_capture
from drivers.glove_patterns import read_stamp
from sessions import Session
from sessions.format import SessionFormatError


def _spawn_record(out, *extra, preexec_fn=None):
    return subprocess.Popen(CAPTURE + ["record", "--glove", "emulated", "--camera", "synthetic:30",
                                       "--out", str(out), "--quiet", *map(str, extra)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=preexec_fn)


def _wait_frames(partial, n, proc, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        if partial.exists():
            try:
                with Session(partial) as s:          # also: readable while being written
                    if s.glove is not None and len(s.glove) >= n:
                        return
            except SessionFormatError:
                pass                                 # file being created
        time.sleep(0.2)
    raise AssertionError("recorder did not record in time")


def test_sigkill_recovery_and_repair(tmp_path):
    out = tmp_path / "killed.h5"
    partial = tmp_path / "killed.h5.partial"
    proc = _spawn_record(out)
    try:
        _wait_frames(partial, 40, proc)
        time.sleep(1.5)
        t_kill = time.monotonic_ns()        # CLOCK_MONOTONIC: the recorder's clock too
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not out.exists() and partial.exists()

    v = run_capture("validate", out, "--json")
    assert v.returncode == 1, v.stdout + v.stderr      # interrupted: not sound ...
    rep = json.loads(v.stdout)
    assert rep["state"] == "recording" and rep["repairable"] and not rep["live"]

    with Session(partial) as s:
        raw = s.glove.raw()
        tg = s.glove.t_host_ns.copy()
        depth_last = s.camera.depth(len(s.camera) - 1)
        tc = s.camera.t_host_ns.copy()
    assert rep["counts"] == {"glove": len(raw), "camera": len(tc)}
    stamps = read_stamp(raw)
    assert np.array_equal(stamps, np.arange(len(stamps))), "frames lost or reordered"
    # ... and every frame received more than 1 s before the kill is there (40 Hz / 30 fps: the
    # last such frame is at most one period older than kill - 1 s).
    assert tg[-1] >= t_kill - 1_000_000_000 - 25_000_000, (t_kill - tg[-1]) / 1e9
    assert tc[-1] >= t_kill - 1_000_000_000 - 34_000_000, (t_kill - tc[-1]) / 1e9

    r = run_capture("validate", out, "--repair")
    assert r.returncode == 0, r.stdout + r.stderr
    assert out.exists() and not partial.exists()
    with Session(out) as s:
        assert s.state == "repaired"
        assert np.array_equal(s.glove.raw(), raw)
        assert np.array_equal(s.glove.t_host_ns, tg)
        assert np.array_equal(s.camera.depth(len(s.camera) - 1), depth_last)
        assert any(e.kind == "repaired" for e in s.events)
    assert run_capture("validate", out).returncode == 0


def _limit_file_size(nbytes):
    def fn():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # write() fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return fn


def _record_until_full(out, limit, *extra):
    proc = _spawn_record(out, "--duration", 30, *extra, preexec_fn=_limit_file_size(limit))
    try:
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, (proc.returncode, stderr)
    assert "Traceback" not in stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "disk full" in lines[0], stderr
    return lines[0]


def test_disk_nearly_full_stops_and_saves(tmp_path):
    """Free space (here: the file size limit) below the reserve: stop and finalise cleanly."""
    out = tmp_path / "full.h5"
    _record_until_full(out, 20_000_000)
    assert out.exists() and not (tmp_path / "full.h5.partial").exists()
    assert run_capture("validate", out).returncode == 0
    with Session(out) as s:
        n = len(s.glove)
        assert n > 0 and len(s.camera) > 0
        assert np.array_equal(read_stamp(s.glove.raw()), np.arange(n))
        assert any(e.kind == "disk_full" for e in s.events)


def test_disk_full_write_failure_keeps_earlier_frames(tmp_path):
    """No reserve: the write itself fails (EFBIG) mid-flush. Frames flushed before are kept:
    validate reports them, --repair salvages them into a sound file."""
    out = tmp_path / "hard.h5"
    partial = tmp_path / "hard.h5.partial"
    _record_until_full(out, 12_000_000, "--disk-reserve", 0)
    assert partial.exists() and not out.exists()
    assert partial.stat().st_size <= 12_000_000
    v = run_capture("validate", out, "--json")
    assert v.returncode == 1, v.stderr
    rep = json.loads(v.stdout)
    assert rep["repairable"] and rep["counts"]["glove"] > 0 and rep["counts"]["camera"] > 0
    r = run_capture("validate", out, "--repair")
    assert r.returncode == 0, r.stdout + r.stderr
    assert out.exists() and not partial.exists()
    with Session(out) as s:
        n = len(s.glove)
        assert n == rep["counts"]["glove"] and len(s.camera) == rep["counts"]["camera"]
        assert np.array_equal(read_stamp(s.glove.raw()), np.arange(n))
        assert np.all(s.camera.t_host_ns > 0) and np.all(np.diff(s.camera.seq) == 1)
        assert s.camera.depth(len(s.camera) - 1).any()
        kinds = [e.kind for e in s.events]
        assert "repaired" in kinds and "disk_full" in kinds


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_cleanly(tmp_path, sig):
    out = tmp_path / "sig.h5"
    proc = _spawn_record(out)
    try:
        _wait_frames(tmp_path / "sig.h5.partial", 10, proc)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    assert "saved" in stdout
    assert out.exists() and not (tmp_path / "sig.h5.partial").exists()
    assert run_capture("validate", out).returncode == 0
    with Session(out) as s:
        assert s.state == "closed" and s.events[-1].kind == "stop"
        assert np.array_equal(read_stamp(s.glove.raw()), np.arange(len(s.glove)))
