"""Command line: record / info / validate / replay / export / demo, good and bad input."""
from __future__ import annotations

import json
import os
import subprocess
import time

import h5py
import numpy as np
import pytest

from helpers import CAPTURE, REPO, assert_one_line_error, run_capture
from drivers.glove_patterns import read_stamp
from sessions import FORMAT_VERSION, Session


def assert_usage_error(proc) -> None:
    """Usage errors: exit 2, one 'capture CMD: error: ...' line pointing at --help, no traceback."""
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("capture ") and "error:" in lines[0] and "--help" in lines[0]


@pytest.fixture(scope="module")
def session_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    out = d / "s.h5"
    r = run_capture("record", "--glove", "emulated", "--camera", "synthetic:20", "--duration", 2.0,
                    "--out", out, "--subject", "s07", "--object", "mug", "--task", "lift",
                    "--notes", "hello")
    assert r.returncode == 0, r.stderr
    assert "saved" in r.stdout
    return out


def test_record_info_validate(session_file):
    info = json.loads(run_capture("info", session_file, "--json").stdout)
    assert info["state"] == "closed" and info["format_version"] == FORMAT_VERSION
    assert info["metadata"]["subject"] == "s07" and info["metadata"]["task"] == "lift"
    g, c = info["streams"]["glove"], info["streams"]["camera"]
    assert g["frames"] > 40 and c["frames"] > 20 and c["kind"] == "depth"
    assert 30 < g["rate_hz"] < 50 and g["dropped"] == 0
    assert info["devices"]["glove"]["byte_order"] == "little"
    text = run_capture("info", session_file, "--events")
    assert text.returncode == 0 and "glove" in text.stdout and "start" in text.stdout
    v = run_capture("validate", session_file, "--json")
    assert v.returncode == 0 and json.loads(v.stdout)["sound"]
    with Session(session_file) as s:
        assert np.array_equal(read_stamp(s.glove.raw()), np.arange(len(s.glove)))
        cal = s.glove.calibration
        assert np.allclose(s.glove.force(3), cal.force(s.glove.raw(3)))


def test_default_output_path(tmp_path):
    r = run_capture("record", "--glove", "emulated", "--duration", 0.5, "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    files = list((tmp_path / "recordings").glob("*.h5"))
    assert len(files) == 1 and files[0].name.endswith("Z.h5")


def test_record_bad_inputs(tmp_path, session_file):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cases = [
        ["record"],                                                      # nothing to record
        ["record", "--glove", "emulated", "--duration", "-1"],
        ["record", "--glove", "emulated", "--out", blocker / "sub" / "x.h5", "--duration", 1],
        ["record", "--glove", "emulated", "--out", session_file, "--duration", 1],   # exists
        ["record", "--glove", "emulated", "--out", tmp_path / "x.txt", "--duration", 1],
        ["record", "--glove", "emulated", "--calib", tmp_path / "nope.json", "--duration", 1],
        ["record", "--glove", "/dev/does-not-exist", "--duration", 1, "--out", tmp_path / "a.h5"],
        ["record", "--camera", "bogus", "--duration", 1, "--out", tmp_path / "b.h5"],
        ["record", "--camera", "replay:/no/such/dir", "--duration", 1, "--out", tmp_path / "c.h5"],
        ["record", "--camera", "replay:" + str(blocker), "--duration", 1, "--out", tmp_path / "d.h5"],
    ]
    before = session_file.read_bytes()
    for args in cases:
        assert_one_line_error(run_capture(*args))
    assert_usage_error(run_capture("record", "--glove", "emulated", "--duration", "abc"))
    assert session_file.read_bytes() == before          # never touched an existing recording
    leftovers = [p.name for p in tmp_path.iterdir() if p.suffix in (".h5", ".partial")]
    assert leftovers == [], leftovers


def _bad_files(tmp_path, session_file):
    png = tmp_path / "image.h5"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + os.urandom(200))
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["data"] = np.arange(10)
    future = tmp_path / "future.h5"
    future.write_bytes(session_file.read_bytes())
    with h5py.File(future, "r+") as f:
        f.attrs["format_version"] = "2.1"
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(session_file.read_bytes()[:5000])
    empty = tmp_path / "empty.h5"
    empty.write_bytes(b"")
    return {"png": png, "other": other, "future": future, "trunc": trunc, "empty": empty,
            "missing": tmp_path / "missing.h5", "dir": tmp_path}


class _Proc:
    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def run_inprocess(capsys, *args) -> _Proc:
    """The real CLI entry point, in this process (28 interpreter start-ups would cost ~10 s)."""
    from capture.cli import main

    capsys.readouterr()
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return _Proc(rc, out.out, out.err)


def test_info_validate_replay_export_bad_files(tmp_path, session_file, capsys):
    bad = _bad_files(tmp_path, session_file)
    for name, p in bad.items():
        for cmd in (["info", p], ["validate", p], ["replay", p, "--seconds", 1],
                    ["export", p, "--hot", tmp_path / "out"]):
            r = run_inprocess(capsys, *cmd)
            assert_one_line_error(r)
            if name == "future":
                assert "version 2.1 is not supported" in r.stderr
            if name == "png":
                assert "PNG" in r.stderr
    r = run_capture("validate", bad["png"], "--json")
    assert r.returncode == 1 and not json.loads(r.stdout)["sound"]
    assert_one_line_error(run_capture("validate", bad["other"], "--repair"))
    assert_usage_error(run_capture("export", session_file))                    # no target
    assert_one_line_error(run_capture("export", session_file, "--hot", bad["png"]))  # a file
    assert_one_line_error(run_capture("replay", session_file, "--speed", 0))
    assert_usage_error(run_capture("info"))
    assert_one_line_error(run_capture("validate", session_file, "--out", tmp_path / "x.h5"))


def test_export_live_session_to_hot(tmp_path, session_file):
    from drivers.hot import HotSequence

    r = run_capture("export", session_file, "--hot", tmp_path / "hot")
    assert r.returncode == 0, r.stderr
    seq = HotSequence(tmp_path / "hot" / "live" / "mug" / "Sequence001" / "Depth001")
    with Session(session_file) as s:
        cam, gi, _ = s.pair_indices(50.0)
        assert len(seq) == len(cam)
        pc = seq[0].pointcloud()
        assert np.allclose(pc["force"], s.glove.force(int(gi[0])))
        assert pc["points"].shape[1] == 3 and (pc["points"][:, 2] > 0).all()


def test_replay_glove_out_serves_the_recorded_frames(session_file):
    from drivers.glove import GloveDevice

    proc = subprocess.Popen(CAPTURE + ["replay", str(session_file), "--glove-out", "--quiet"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("glove stream on "), line + proc.stderr.read()
        dev = GloveDevice(line.split()[-1]).start()
        got = []
        t_end = time.monotonic() + 10
        while time.monotonic() < t_end:
            try:
                got.append(dev.read(timeout=1.0).raw)
            except Exception:
                break
        dev.close()
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "replayed" in out
    with Session(session_file) as s:
        raw = s.glove.raw()
    assert len(got) > len(raw) // 2
    stamps = read_stamp(np.stack(got))
    assert np.all(np.diff(stamps) > 0)                 # in order
    for r_, st in zip(got, stamps):                    # and bit-exact
        assert np.array_equal(r_, raw[st])


def test_replay_prints_rates(session_file):
    r = run_capture("replay", session_file, "--speed", 4)
    assert r.returncode == 0, r.stderr
    with Session(session_file) as s:
        assert f"glove {len(s.glove)} frames" in r.stdout
        assert f"camera {len(s.camera)} frames" in r.stdout


def test_set_time_offset_refuses_live_and_stores(tmp_path, session_file):
    from sessions import set_time_offset
    from sessions.format import SessionFormatError

    p = tmp_path / "copy.h5"
    p.write_bytes(session_file.read_bytes())
    set_time_offset(p, -2_500_000, 12.5, source="test")
    info = json.loads(run_capture("info", p, "--json").stdout)
    assert info["time_offset_ns"] == -2_500_000 and info["drift_ppm"] == 12.5
    assert run_capture("validate", p).returncode == 0
    part = tmp_path / "x.h5.partial"
    from sessions import SessionWriter
    w = SessionWriter(part)
    w.flush()
    w.abort()
    with pytest.raises(SessionFormatError):
        set_time_offset(part, 1)


def test_demo_runs(tmp_path):
    from recon.net.tracker import SHIPPED

    r = run_capture("demo", "--duration", 2, "--out", tmp_path / "demo.h5",
                    "--reconstruct-frames", 4, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "sound" in r.stdout and "camera" in r.stdout
    with Session(tmp_path / "demo.h5") as s:
        assert s.camera.kind == "points" and len(s.camera) > 20 and len(s.glove) > 40
        # the first 4 camera frames that have a glove frame within the pairing window (on a
        # loaded machine the glove may start after the first camera frame: that one is skipped)
        from recon.reconstruct import ReconstructConfig
        ci = s.pair_indices(ReconstructConfig().max_skew_ms)[0]
        paired = int(np.isin(ci, np.arange(4)).sum())
    assert paired >= 1
    if SHIPPED.exists():       # the demo ends with a reconstruction of what it recorded
        from sessions.reconstruction import open_reconstruction

        with open_reconstruction(tmp_path / "demo.recon.h5") as rec:
            assert rec.frames == paired and rec.status == "complete"
            assert rec.hand(0).vertices.shape[1] == 3
    else:
        assert "no reconstruction at the end" in r.stdout


def test_demo_checks_its_model_before_recording(tmp_path):
    r = run_capture("demo", "--duration", 1, "--out", tmp_path / "demo.h5",
                    "--reconstruct-frames", 3, "--model", tmp_path / "nope.safetensors")
    assert_one_line_error(r)
    assert "nope.safetensors" in r.stderr and "recording" not in r.stdout
    assert not (tmp_path / "demo.h5").exists()


def test_record_out_names_a_directory(tmp_path):
    d = tmp_path / "folder.h5"
    d.mkdir()
    r = run_capture("record", "--glove", "none", "--camera", "synthetic", "--duration", 1,
                    "--out", d)
    assert_one_line_error(r)
    assert "is a directory" in r.stderr and "already exists" not in r.stderr, r.stderr
    assert list(d.iterdir()) == []
    r = run_capture("record", "--glove", "none", "--camera", "synthetic", "--duration", 1,
                    "--out", tmp_path)                     # a folder without .h5
    assert_one_line_error(r)
    assert "is a directory" in r.stderr, r.stderr


def test_record_out_on_a_filesystem_without_files(tmp_path):
    r = run_capture("record", "--glove", "none", "--camera", "synthetic", "--duration", 1,
                    "--out", "/proc/x.h5")
    assert_one_line_error(r)
    assert "cannot create files in /proc" in r.stderr, r.stderr
    assert "no such directory" not in r.stderr, r.stderr
