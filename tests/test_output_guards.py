"""No output option writes over a recording, a result or the command's own input: each is
refused with one line before any work, and the file is unchanged (drivers.fileio.replace_refusal)."""
from __future__ import annotations

import hashlib

import pytest

from helpers import assert_one_line_error, run_capture
from helpers import recon_data as R
from drivers.fileio import atomic_write_text, replace_refusal


def _sha(p) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture
def session(tmp_path):
    return R.points_session(tmp_path / "rec.h5", frames=2)


def test_atomic_writes_never_replace_an_hdf5_file(tmp_path, session):
    before = _sha(session)
    with pytest.raises(FileExistsError, match="existing HDF5 file"):
        atomic_write_text(session, "{}")
    assert _sha(session) == before and not list(tmp_path.glob(".rec.h5.*"))
    other = tmp_path / "calibration.json"
    other.write_text("old")
    atomic_write_text(other, "new")                 # any other file is replaced as before
    assert other.read_text() == "new"
    assert replace_refusal(other) is None and replace_refusal(tmp_path / "absent.json") is None
    assert "also an input" in replace_refusal(other, inputs=(str(other),))


@pytest.mark.parametrize("argv", [
    ["calibrate", "tare", "--from", "{s}", "--out", "{s}"],
    ["calibrate", "tare", "--from", "{s}", "--out", "cal.json", "--save-frames", "{s}"],
    ["calibrate", "sync", "{s}", "--out", "{s}"],
    ["calibrate", "extrinsics", "--points", "cloud.npy", "--out", "{s}"],
    ["eval", "prior", "--data", "{d}", "--out", "{s}"],
    ["glove-dump", "dump.bin", "--npy", "{s}"],
])
def test_commands_refuse_to_write_over_a_recording(tmp_path, session, argv):
    import numpy as np

    np.save(tmp_path / "cloud.npy", np.zeros((10, 3)))
    (tmp_path / "dump.bin").write_bytes(b"\x00" * 100)
    before = _sha(session)
    args = [a.format(s=session, d=tmp_path) for a in argv]
    r = run_capture(*args, cwd=tmp_path)
    assert_one_line_error(r)
    assert "refusing to write over it" in r.stderr or "also an input" in r.stderr, r.stderr
    assert _sha(session) == before


def test_tare_refuses_its_own_input_file(tmp_path, session):
    import numpy as np

    rest = tmp_path / "rest.npz"
    np.savez(rest, raw=np.zeros((3, 24, 48), np.uint16), load=np.array(0.0))
    before = _sha(rest)
    r = run_capture("calibrate", "tare", "--from", rest, "--out", rest, cwd=tmp_path)
    assert_one_line_error(r)
    assert "also an input" in r.stderr and _sha(rest) == before


def test_exports_refuse_to_write_over_the_result_or_its_session(tmp_path, tiny_box_sim):
    import shutil

    from sessions.reconstruction import result_path

    s = tmp_path / "s.h5"
    shutil.copy(R.sessions_of(tiny_box_sim)[0], s)
    r = run_capture("reconstruct", s, "--model", R.checkpoint(), "--threads", "1", "--frames", "0:1")
    assert r.returncode == 0, r.stderr
    res = result_path(s)
    sums = {p: _sha(p) for p in (s, res)}
    for opt, target in (("--gltf", res), ("--gltf", s), ("--params", res)):
        e = run_capture("export", res, opt, target)
        assert_one_line_error(e)
        assert "refusing to write over it" in e.stderr or "also an input" in e.stderr, e.stderr
    assert {p: _sha(p) for p in sums} == sums
    cut = tmp_path / "cut.recon.h5"                 # a damaged result is named as such
    data = res.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    e = run_capture("export", cut, "--gltf", tmp_path / "cut.glb")
    assert_one_line_error(e)
    assert "damaged or truncated" in e.stderr and not (tmp_path / "cut.glb").exists(), e.stderr
    ok = run_capture("export", res, "--gltf", tmp_path / "scene.glb")
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "scene.glb").stat().st_size > 100
