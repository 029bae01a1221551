"""Bad input through the real CLI (issue 14, "Bad input found"): one clear line and a non-zero
exit, never a traceback, never a third-party library's own message or log line."""
from __future__ import annotations

import numpy as np
import pytest

from helpers import assert_one_line_error, run_capture


# ---- calibrate extrinsics --points / --image ------------------------------------------------
def _points_file(tmp_path, case: str):
    if case == "random":
        p = tmp_path / "random.bin"
        p.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    elif case == "pickled":
        p = tmp_path / "objects.npy"
        np.save(p, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    elif case == "pickled-npz":
        p = tmp_path / "objects.npz"
        np.savez(p, points=np.array([{"a": 1}], dtype=object))
    elif case == "empty-npz":
        p = tmp_path / "empty.npz"
        np.savez(p)
    elif case == "truncated":
        p = tmp_path / "cut.npy"
        np.save(p, np.random.default_rng(0).random((100, 3)))
        p.write_bytes(p.read_bytes()[:200])
    elif case == "strings":
        p = tmp_path / "words.npy"
        np.save(p, np.array([["a", "b", "c"]]))
    elif case == "hdf5":
        p = tmp_path / "session.npy"
        p.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(100))
    elif case == "empty":
        p = tmp_path / "empty.npy"
        p.write_bytes(b"")
    elif case == "directory":
        p = tmp_path / "dir.npy"
        p.mkdir()
    else:
        raise AssertionError(case)
    return p


@pytest.mark.parametrize("case", ["random", "pickled", "pickled-npz", "empty-npz", "truncated",
                                  "strings", "hdf5", "empty", "directory"])
def test_extrinsics_bad_points_file_is_one_clear_line(tmp_path, case):
    p = _points_file(tmp_path, case)
    proc = run_capture("calibrate", "extrinsics", "--points", p, "--out", tmp_path / "e.json")
    assert_one_line_error(proc)
    err = proc.stderr
    assert p.name in err
    # numpy's own advice is not for the user: this command never loads pickles
    assert "allow_pickle" not in err and "pickle.load" not in err
    assert "internal error" not in err and "list index" not in err
    assert not (tmp_path / "e.json").exists()


def test_extrinsics_pickled_points_say_why(tmp_path):
    p = _points_file(tmp_path, "pickled")
    proc = run_capture("calibrate", "extrinsics", "--points", p, "--out", tmp_path / "e.json")
    assert_one_line_error(proc)
    assert "Python objects" in proc.stderr


def test_extrinsics_good_points_still_work(tmp_path):
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.3, 0.3, (2000, 2))
    pts = np.column_stack([xy, 0.8 + 0.001 * rng.standard_normal(2000)])
    p = tmp_path / "table.npz"
    np.savez(p, points=pts)
    proc = run_capture("calibrate", "extrinsics", "--points", p, "--out", tmp_path / "e.json")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "e.json").is_file()


@pytest.mark.parametrize("case", ["damaged-png", "random", "missing", "directory"])
def test_read_image_is_quiet_and_clear(tmp_path, capfd, case):
    """OpenCV prints '[ WARN:0@...]' / '[ERROR:0@...]' on the C++ side (fd 2) for a missing or
    damaged image; the reader silences it and raises one clear error instead."""
    from calib.extrinsics import ExtrinsicsError
    from calib.extrinsics_job import _read_image

    p = tmp_path / "board.png"
    if case == "damaged-png":
        p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"x" * 28)
    elif case == "random":
        p.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    elif case == "directory":
        p.mkdir()
    capfd.readouterr()
    with pytest.raises(ExtrinsicsError, match="cannot read image"):
        _read_image(str(p))
    out, err = capfd.readouterr()
    assert "WARN" not in err and "ERROR" not in err and err == "", err
    # the log level is restored afterwards
    import cv2.utils.logging as cvlog
    assert cvlog.getLogLevel() != cvlog.LOG_LEVEL_SILENT


@pytest.mark.parametrize("case", ["damaged-png", "missing"])
def test_extrinsics_bad_image_is_one_clear_line_through_the_cli(tmp_path, case):
    p = tmp_path / "board.png"
    if case == "damaged-png":
        p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"x" * 28)
    proc = run_capture("calibrate", "extrinsics", "--image", p, "--intrinsics",
                       "500,500,320,240", "--out", tmp_path / "e.json")
    assert_one_line_error(proc)
    assert "WARN" not in proc.stderr and "ERROR:" not in proc.stderr
    assert "board.png" in proc.stderr


def test_read_image_reads_a_real_image(tmp_path):
    import cv2

    from calib.extrinsics_job import _read_image

    img = (np.arange(64 * 48) % 256).astype(np.uint8).reshape(48, 64)
    p = tmp_path / "board.png"
    assert cv2.imwrite(str(p), img)
    np.testing.assert_array_equal(_read_image(str(p)), img)


# ---- numeric options: eval -----------------------------------------------------------------
@pytest.mark.parametrize("option,value", [
    ("--noise-mm", "nan"), ("--noise-mm", "inf"), ("--noise-mm", "-1"),
    ("--noise-corr", "nan"), ("--noise-corr", "1"), ("--noise-corr", "inf"),
    ("--iterations", "-1"), ("--iterations", "nan"),
    ("--max-frames", "0"), ("--max-sequences", "0"), ("--threads", "0"),
    ("--seed", "-1"), ("--seed", "1.5"),
])
@pytest.mark.parametrize("what", ["refine", "ablation"])
def test_eval_numeric_options_refused_at_parse_time(tmp_path, what, option, value):
    # --data names a directory that exists: only the number can be what is refused
    proc = run_capture("eval", what, "--data", tmp_path, option, value)
    assert_one_line_error(proc)
    assert proc.returncode == 2
    assert option in proc.stderr and "expected" in proc.stderr
