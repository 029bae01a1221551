"""`capture calibrate tare|force|extrinsics|sync` through the real CLI (subprocesses), against
the virtual calibration bench (calib/bench.py: a virtual glove on a pty), synthetic images,
depth and session files: the good paths and the bad-input paths (clear one-line error, non-zero
exit, no file written)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from calib.bench import BenchGlove
from helpers.tap_session import write_tap_session
from helpers import assert_one_line_error, run_capture
from drivers.glove_convert import GloveCalibration, default_calibration
from drivers.glove_layout import default_layout

LAYOUT = default_layout()
# thumb2 = block 1-1 (A=3.48893 b=2.28259 k=0.59433 d=0.46984); loads spanning its curve.
LOADS = "0.003,0.03,0.3,2,8,25"


def no_files(d):
    return sorted(p.name for p in d.iterdir())


def main_inproc(capsys, *args, stdin: str = ""):
    """The CLI's main() in this process (argument checks that need no device: fast)."""
    import io
    import sys

    from capture.cli import main

    old = sys.stdin
    sys.stdin = io.StringIO(stdin)
    try:
        rc = main([str(a) for a in args])
    finally:
        sys.stdin = old
    out, err = capsys.readouterr()
    return rc, out, err


def assert_inproc_error(rc, out, err, msg):
    assert rc != 0 and msg in err, (rc, out, err)
    assert len([l for l in err.splitlines() if l.strip()]) == 1, err


# ---- tare -----------------------------------------------------------------------------------------
def test_tare_emulated_writes_calibration(tmp_path):
    out = tmp_path / "cal.json"
    proc = run_capture("calibrate", "tare", "--glove", "emulated", "--seconds", "0.5", "--out", out,
                       "--drift")
    assert proc.returncode == 0, proc.stderr
    assert "0 taxels masked" in proc.stdout
    cal = GloveCalibration.load(out)
    _, b, _, _ = default_calibration().params()
    conn = LAYOUT.connected
    # The bench rests at each block's b: the tare is that level (counts), nothing masked.
    assert np.abs(cal.tare[conn] - b[conn] * 4095 / 5.02).max() < 2.0
    assert not cal.mask.any()
    assert cal.source.startswith("capture calibrate tare")
    assert cal.drift["enabled"] is True          # drift tracking on for sessions recorded with it


def test_tare_flags_faulty_taxels_on_a_port(tmp_path):
    cells = [tuple(int(x) for x in LAYOUT.cells[i]) for i in (3, 50, 77)]
    with BenchGlove(dead=[cells[0]], stuck=[cells[1]], noisy=[cells[2]]) as g:
        out = tmp_path / "cal.json"
        base = tmp_path / "base.csv"
        default_calibration().save(base)          # the block-table CSV as the base
        proc = run_capture("calibrate", "tare", "--glove", g.path, "--seconds", "1", "--out", out,
                           "--calib", base)
    assert proc.returncode == 0, proc.stderr
    cal = GloveCalibration.load(out)
    assert {tuple(x) for x in np.argwhere(cal.mask).tolist()} == set(cells)
    assert "dead" in proc.stdout and "stuck" in proc.stdout and "noisy" in proc.stdout


def test_tare_bad_inputs(tmp_path, capsys):
    out = tmp_path / "cal.json"
    # a device that cannot be opened
    proc = run_capture("calibrate", "tare", "--glove", "/dev/ttyNOPE9", "--out", out)
    assert_one_line_error(proc)
    assert "ttyNOPE9" in proc.stderr
    # all-zero stream (glove unpowered)
    everything = [tuple(int(x) for x in c) for c in LAYOUT.cells]
    with BenchGlove(dead=everything) as g:
        proc = run_capture("calibrate", "tare", "--glove", g.path, "--seconds", "0.5", "--out", out)
    assert_one_line_error(proc)
    assert "all taxels read 0" in proc.stderr
    # a bad base calibration file, a bad output directory, a bad duration
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something else"}')
    for args, msg in [(["--calib", bad, "--out", out], "not a glove calibration"),
                      (["--out", tmp_path / "no" / "c.json"], "does not exist"),
                      (["--seconds", "0", "--out", out], "--seconds")]:
        assert_inproc_error(*main_inproc(capsys, "calibrate", "tare", "--glove", "emulated", *args),
                            msg)
    assert no_files(tmp_path) == ["bad.json"]


# ---- force -----------------------------------------------------------------------------------------
def test_force_interactive_on_the_bench(tmp_path):
    out, rec = tmp_path / "cal.json", tmp_path / "rec.npz"
    n = len(LOADS.split(",")) + 1
    proc = run_capture("calibrate", "force", "--glove", "emulated", "--loads", LOADS,
                       "--region", "thumb2", "--seconds", "0.4", "--settle", "0.2",
                       "--out", out, "--save-recording", rec, input="\n" * n)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("press Enter") == n
    assert "place 0.3 N on thumb2" in proc.stdout
    cal = GloveCalibration.load(out)
    blk = {b.name: b for b in cal.blocks}["1-1"]
    true = {b.name: b for b in default_calibration().blocks}["1-1"]
    for p in "Abkd":
        assert getattr(blk, p) == pytest.approx(getattr(true, p), rel=0.02)
    assert cal.tare is not None and cal.meta["force_fit"]["regions"] == ["thumb2"]
    # the same recording refits from the file, per taxel
    out2 = tmp_path / "cal2.json"
    proc = run_capture("calibrate", "force", "--from-files", rec, "--mode", "taxel", "--out", out2)
    assert proc.returncode == 0, proc.stderr
    cal2 = GloveCalibration.load(out2)
    assert np.isfinite(cal2.taxel_params[0]).sum() == 12


def test_force_bad_inputs(tmp_path, capsys):
    out = tmp_path / "cal.json"
    # the operator stops answering (stdin closed) half way
    proc = run_capture("calibrate", "force", "--glove", "emulated", "--loads", "1,2,5",
                       "--region", "thumb2", "--seconds", "0.3", "--settle", "0", "--out", out,
                       input="\n\n")
    assert_one_line_error(proc)
    assert "aborted" in proc.stderr
    # ... or aborts
    proc = run_capture("calibrate", "force", "--glove", "emulated", "--loads", "1,2,5",
                       "--region", "thumb2", "--seconds", "0.3", "--out", out, input="q\n")
    assert_one_line_error(proc)
    # no load placed: a real port (not the bench) whose taxels never move
    with BenchGlove() as g:
        proc = run_capture("calibrate", "force", "--glove", g.path, "--loads", "1,2,5",
                           "--region", "thumb2", "--seconds", "0.3", "--settle", "0",
                           "--out", out, input="\n" * 4)
    assert_one_line_error(proc)
    assert "no response" in proc.stderr
    junk = tmp_path / "junk.npz"
    np.savez(junk, something=np.zeros(3))
    import h5py
    with h5py.File(tmp_path / "rec.h5", "w"):
        pass
    for args, msg in [
        (["--glove", "emulated", "--loads", "1,x", "--region", "thumb2"], "bad --loads"),
        (["--glove", "emulated", "--loads", "1,-2", "--region", "thumb2"], "> 0"),
        (["--glove", "emulated", "--loads", "1,2,5", "--region", "pinky9"], "unknown region"),
        (["--glove", "emulated", "--loads", "1,2,2", "--region", "thumb2"], "at least 3 distinct loads, got 2"),
        (["--from-files", junk, "--region", "thumb2,thumb1"], "at most one --region"),
        (["--glove", "/dev/ttyNOPE9", "--loads", "1,2,5", "--region", "thumb2"], "ttyNOPE9"),
        (["--from-files", tmp_path / "missing.npz"], "cannot read load recording"),
        (["--from-files", junk], "not a load recording"),
        (["--from-files", tmp_path / "rec.h5"], "is an HDF5 file, not a load recording (.npz)"),
    ]:
        assert_inproc_error(*main_inproc(capsys, "calibrate", "force", *args, "--out", out,
                                         stdin="\n" * 5), msg)
    assert no_files(tmp_path) == ["junk.npz", "rec.h5"]


# ---- extrinsics ---------------------------------------------------------------------------------
def test_extrinsics_from_image_and_bad_inputs(tmp_path, capsys):
    import cv2

    from calib.extrinsics import BoardSpec, pose_error
    from helpers.boards import render_board

    spec = "charuco:5x7:0.04:0.03:DICT_5X5_100"
    img, T_true = render_board(BoardSpec.parse(spec), (0.3, -0.25, 0.2), np.array([-0.06, -0.1, 0.6]))
    cv2.imwrite(str(tmp_path / "board.png"), img)
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((800, 1280), 128, np.uint8))
    intr = "900,900,640,400"
    out = tmp_path / "ext.json"
    proc = run_capture("calibrate", "extrinsics", "--image", tmp_path / "board.png", "--intrinsics",
                       intr, "--board", spec, "--out", out)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["format"] == "vitam-extrinsics" and doc["method"] == "charuco"
    dt, dang = pose_error(np.array(doc["T_world_camera"]), T_true)
    assert dt < 0.002 and dang < 0.5
    out.unlink()
    for args, msg in [
        (["--image", tmp_path / "blank.png", "--intrinsics", intr], "no ChArUco board found"),
        (["--image", tmp_path / "nothing.png", "--intrinsics", intr], "cannot read image"),
        (["--image", tmp_path / "board.png"], "--intrinsics"),
        (["--image", tmp_path / "board.png", "--intrinsics", "1,2"], "bad --intrinsics"),
        (["--image", tmp_path / "board.png", "--intrinsics", intr, "--board", "charuco:5"], "bad board"),
        (["--camera", "replay:" + str(tmp_path / "nope")], "does not exist"),
        ([], "exactly one of"),
    ]:
        assert_inproc_error(*main_inproc(capsys, "calibrate", "extrinsics", *args, "--out", out),
                            msg)
    assert not out.exists()


def test_extrinsics_table_plane_from_camera_and_points(tmp_path):
    out = tmp_path / "ext.json"
    # The synthetic camera's biggest plane is a wall 900 mm in front of it.
    proc = run_capture("calibrate", "extrinsics", "--camera", "synthetic", "--frames", "2",
                       "--out", out)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["method"] == "table-plane"
    assert doc["residual"]["camera_height_m"] == pytest.approx(0.9, abs=0.005)
    T = np.array(doc["T_world_camera"])
    assert T[:3, 2] @ [0, 0, 1] < -0.999 or abs(T[2, 2] + 1) < 1e-3   # optical axis points down
    # no OAK camera attached (or no depthai): a one-line message, no file
    proc = run_capture("calibrate", "extrinsics", "--camera", "oak", "--out", tmp_path / "e3.json")
    assert_one_line_error(proc)
    assert "OAK" in proc.stderr
    # a saved cloud without a plane
    pts = tmp_path / "p.npy"
    np.save(pts, np.random.default_rng(0).uniform(-1, 1, (3000, 3)) + [0, 0, 2])
    proc = run_capture("calibrate", "extrinsics", "--points", pts, "--out", tmp_path / "e2.json")
    assert_one_line_error(proc)
    assert "no table plane" in proc.stderr
    assert not (tmp_path / "e2.json").exists() and not (tmp_path / "e3.json").exists()


# ---- sync --------------------------------------------------------------------------------------------
def test_sync_session_recovers_offset_and_writes_it(tmp_path):
    from calib.files import TimeOffset
    from sessions.calibrate import SyncJob, run_time_sync
    from sessions import Session

    path = write_tap_session(tmp_path / "S.h5", offset_s=0.18)
    out = tmp_path / "offset.json"
    proc = run_capture("calibrate", "sync", path, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "offset +1" in proc.stdout
    doc = TimeOffset.load(out)
    assert abs(doc.offset_ns - 180_000_000) < 25_000_000
    with Session(path) as s:               # no --write: the session keeps its offset
        assert s.time_offset_ns == 0
        assert doc.t_ref_ns == int(s.glove.t_host_ns[0])
    res = run_time_sync(SyncJob(path, write=True)).result
    assert abs(res.offset_s - 0.18) < 0.025 and res.n_events == 4
    with Session(path) as s:
        assert s.time_offset_ns == res.offset_ns and s.drift_ppm == 0.0


def test_sync_bad_inputs(tmp_path, capsys):
    from sessions.writer import SessionWriter, WriterConfig

    notes = tmp_path / "notes.h5"
    notes.write_text("hello")
    proc = run_capture("calibrate", "sync", notes, "--write")
    assert_one_line_error(proc)
    assert_inproc_error(*main_inproc(capsys, "calibrate", "sync", tmp_path / "missing.h5"),
                        "no such session")
    # a session with a glove stream only
    p = tmp_path / "glove_only.h5"
    w = SessionWriter(p, config=WriterConfig(swmr=False))
    w.append_glove(np.zeros((50, 24, 48), np.uint16), np.arange(50) * 25_000_000, np.arange(50))
    w.close(final={})
    assert_inproc_error(*main_inproc(capsys, "calibrate", "sync", p, "--write"), "no camera frames")


def test_calibrate_without_a_subcommand(capsys):
    assert_inproc_error(*main_inproc(capsys, "calibrate"), "say what to calibrate")
