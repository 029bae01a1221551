"""Repair of a recording cut by a full disk: rows allocated but never written are dropped.

When the disk fills, the writer's resizes (dataset extents: SWMR metadata, written at once) can
reach the file while the rows themselves (in HDF5's chunk cache until the next flush) never do:
the file then has tail rows that read as the fill value 0 (host times, sequence numbers, colour
offsets) or whose chunks were never stored (depth). Here that state is made with h5py from a
finished file, exactly as the audit found it (camera: 9 such rows, 6 of them with their depth
chunk written but not their times), and, where the machine allows a tmpfs mount (root), for
real with a full 12 MB disk.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import time

import h5py
import numpy as np
import pytest

from helpers import REPO, CAPTURE, assert_one_line_error, run_capture
from drivers.camera import Intrinsics
from sessions import Session, SessionWriter, WriterConfig
from sessions import format as F
from sessions.validate import complete_counts, validate

K = Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)
NG, NC = 100, 20                       # frames really written
GLOVE_DT, CAM_DT = 25_000_000, 33_333_333
T0 = 10**12


def _write_session(path, backwards_at=None):
    """A finished live-style session (glove with receive times, depth + JPEG colour)."""
    rng = np.random.default_rng(1)
    raw = rng.integers(1, 4096, (NG, 24, 48), dtype=np.uint16)
    tg = T0 + np.arange(NG, dtype=np.int64) * GLOVE_DT
    depth = rng.integers(1, 5000, (NC, K.height, K.width), dtype=np.uint16)
    tc = T0 + np.arange(NC, dtype=np.int64) * CAM_DT
    if backwards_at is not None:
        tc[backwards_at] = tc[backwards_at - 2]          # a real problem repair cannot fix
    color = [np.full((K.height, K.width, 3), 40 + i, np.uint8) for i in range(NC)]
    w = SessionWriter(path, camera_kind="depth", depth_shape=(K.height, K.width),
                      intrinsics=K.to_dict(), glove_receive_times=True,
                      color={"codec": "jpeg", "quality": 90}, config=WriterConfig(swmr=True))
    for a in range(0, NG, 37):
        w.append_glove(raw[a:a + 37], tg[a:a + 37], np.arange(a, min(a + 37, NG)),
                       t_receive_ns=tg[a:a + 37] + 1000)
    for a in range(0, NC, 7):
        b = min(a + 7, NC)
        w.append_depth(depth[a:b], tc[a:b], tc[a:b] + 5, np.arange(a, b), color=color[a:b])
    w.add_events([(T0, "start", "recording started (glove, camera)")])
    w.close(final={})
    return raw, tg, depth, tc


def _cut_by_full_disk(path, cam_rows=9, cam_depth_rows=6, glove_rows=40, glove_time_rows=10):
    """Rename ``path`` to its .partial and leave it as a full disk does: state 'recording';
    every per-frame dataset extended by the rows of the batches that never reached the disk
    (fill value 0, depth chunks not stored); the depth chunks of the first ``cam_depth_rows`` of
    them written, but not their times; glove times of the first ``glove_time_rows`` written but
    not their raw counts (the glove's chunk on disk is the older copy)."""
    partial = F.partial_path(path)
    path.rename(partial)
    rng = np.random.default_rng(2)
    with h5py.File(partial, "r+") as f:
        f[F.STATE][0] = F.STATE_RECORDING
        for name in (F.C_DEPTH, F.C_T, F.C_TDEV, F.C_SEQ, F.C_COLOR_END, F.C_COLOR_T,
                     F.C_COLOR_TDEV):
            f[name].resize(NC + cam_rows, axis=0)
        if cam_rows:
            f[F.C_COLOR].resize(f[F.C_COLOR].shape[0] + 5000, axis=0)   # their colour bytes
        for i in range(NC, NC + cam_depth_rows):
            f[F.C_DEPTH][i] = rng.integers(1, 5000, (K.height, K.width), dtype=np.uint16)
        for name in (F.G_RAW, F.G_T, F.G_SEQ, F.G_TRECV):
            f[name].resize(NG + glove_rows, axis=0)
        t = T0 + np.arange(NG, NG + glove_time_rows, dtype=np.int64) * GLOVE_DT
        f[F.G_T][NG:NG + glove_time_rows] = t
        f[F.G_SEQ][NG:NG + glove_time_rows] = np.arange(NG, NG + glove_time_rows)
        f[F.G_TRECV][NG:NG + glove_time_rows] = t + 1000
    return partial


def _digest(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_repair_drops_rows_never_written_when_the_disk_filled(tmp_path):
    out = tmp_path / "b.h5"
    raw, tg, depth, tc = _write_session(out)
    partial = _cut_by_full_disk(out)
    with Session(partial) as s:                  # the reader's count: the extents
        assert len(s.camera) == NC + 9 and len(s.glove) == NG + 40
        assert complete_counts(s.f) == {"glove": NG, "camera": NC}

    v = run_capture("validate", partial, "--json")
    assert v.returncode == 1, v.stdout + v.stderr
    rep = json.loads(v.stdout)
    assert rep["repairable"] and rep["counts"] == {"glove": NG, "camera": NC}
    assert not any("backwards" in p for p in rep["problems"]), rep["problems"]
    assert any("camera: 9 frame(s) allocated but never written" in w for w in rep["warnings"])
    assert any("glove: 40 frame(s) allocated but never written" in w for w in rep["warnings"])

    rep_out = tmp_path / "b_rep.h5"
    r = run_capture("validate", "--repair", partial, "--out", rep_out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "NOT sound" not in r.stdout and ": sound (repaired" in r.stdout, r.stdout
    assert rep_out.exists() and not partial.exists()     # sound: the .partial may go
    assert not list(tmp_path.glob("*.repair-tmp")) and not list(tmp_path.glob("*salvage*"))
    assert validate(rep_out).sound
    with Session(rep_out) as s:
        assert s.state == "repaired"
        assert len(s.glove) == NG and len(s.camera) == NC
        for name in (F.C_DEPTH, F.C_T, F.C_TDEV, F.C_SEQ, F.C_COLOR_END, F.C_COLOR_T,
                     F.C_COLOR_TDEV):
            assert s.f[name].shape[0] == NC, name            # every camera dataset alike
        for name in (F.G_RAW, F.G_T, F.G_SEQ, F.G_TRECV):
            assert s.f[name].shape[0] == NG, name
        assert s.f[F.C_COLOR].shape[0] == int(s.f[F.C_COLOR_END][NC - 1])
        assert np.array_equal(s.camera.t_host_ns, tc) and np.array_equal(s.glove.t_host_ns, tg)
        assert np.array_equal(s.camera.seq, np.arange(NC))
        assert np.array_equal(s.camera.depth(NC - 1), depth[-1])
        assert np.array_equal(s.glove.raw(), raw)
        assert s.camera.color(NC - 1).shape == (K.height, K.width, 3)
        summ = s.summary()
        assert summ["streams"]["camera"]["duration_s"] == pytest.approx((NC - 1) * CAM_DT / 1e9)
        assert summ["streams"]["glove"]["duration_s"] == pytest.approx((NG - 1) * GLOVE_DT / 1e9)
        assert summ["duration_s"] == pytest.approx((NG - 1) * GLOVE_DT / 1e9)
        assert s.final["frames"] == {"glove": NG, "camera": NC}
    info = run_capture("info", rep_out, "--json")
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout)["duration_s"] == pytest.approx((NG - 1) * GLOVE_DT / 1e9)


@pytest.mark.parametrize("unwritten", [0, 9], ids=["killed", "disk-full"])
def test_repair_keeps_the_partial_when_the_result_is_not_sound(tmp_path, unwritten):
    """A problem repair cannot remove (host times going backwards among the written frames):
    the repaired copy is written for use, but one line and a non-zero exit say it is not sound,
    and the .partial stays untouched beside it."""
    out = tmp_path / "bad.h5"
    _write_session(out, backwards_at=12)
    partial = _cut_by_full_disk(out, cam_rows=unwritten, cam_depth_rows=min(unwritten, 6),
                                glove_rows=4 * unwritten, glove_time_rows=unwritten)
    before = _digest(partial)
    rep_out = tmp_path / "bad_rep.h5"
    r = run_capture("validate", "--repair", partial, "--out", rep_out)
    assert_one_line_error(r)
    line = r.stderr.strip().splitlines()[-1]
    assert "not sound" in line and "backwards" in line and "kept too" in line, line
    assert partial.exists() and _digest(partial) == before
    assert rep_out.exists() and not list(tmp_path.glob("*.repair-tmp"))
    with Session(rep_out) as s:           # the complete frames, in a finalised file
        assert s.state != "recording" and len(s.camera) > 0
        assert np.all(s.camera.t_host_ns > 0)


def _tmpfs(path, size):
    if os.geteuid() != 0:
        pytest.skip("a real full disk needs a tmpfs mount (root)")
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")


def test_real_full_disk_repairs_sound_and_keeps_partial_on_failure(tmp_path):
    full = tmp_path / "full"
    _tmpfs(full, "12m")
    try:
        out = full / "b.h5"
        t = time.monotonic()
        rec = subprocess.run(CAPTURE + ["record", "--glove", "emulated", "--camera", "synthetic",
                                        "--duration", "10", "--out", str(out), "--quiet",
                                        "--disk-reserve", "0"],
                             cwd=REPO, capture_output=True, text=True, timeout=60)
        wall = time.monotonic() - t
        assert rec.returncode == 1 and "disk full" in rec.stderr, rec.stderr
        partial = F.partial_path(out)
        assert partial.exists()
        before = _digest(partial)
        # repairing in place needs room the full disk does not have: refused, .partial kept
        r = run_capture("validate", "--repair", out)
        if r.returncode != 0:
            assert_one_line_error(r)
            assert partial.exists() and _digest(partial) == before and not out.exists()
            assert not list(full.glob("*.repair-tmp"))
        rep_out = tmp_path / "b_rep.h5"
        if partial.exists():
            r = run_capture("validate", "--repair", partial, "--out", rep_out)
            assert r.returncode == 0, r.stdout + r.stderr
            assert not partial.exists()
        else:                                       # the in-place repair found room
            rep_out = out
        assert validate(rep_out).sound
        with Session(rep_out) as s:
            assert len(s.camera) > 0 and len(s.glove) > 0
            assert np.all(s.camera.t_host_ns > 0) and np.all(np.diff(s.camera.seq) == 1)
            assert np.all(s.glove.t_host_ns > 0) and np.all(np.diff(s.glove.seq) == 1)
            assert s.camera.depth(len(s.camera) - 1).any()
            assert 0 < s.summary()["duration_s"] < wall
    finally:
        subprocess.run(["umount", str(full)], capture_output=True)
