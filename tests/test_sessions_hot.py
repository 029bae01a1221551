"""HOT import -> session -> export round trips (self-made data and ../shared/hot_sample)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from helpers import assert_one_line_error, run_capture
from helpers.hot_data import make_hot_sequence
from drivers.hot import HotSequence, load_npz_safe
from sessions import Session


def assert_same_sequence(a: Path, b: Path) -> None:
    sa, sb = HotSequence(a), HotSequence(b)
    assert [f.path.name for f in sa.frames] == [f.path.name for f in sb.frames]
    for fa, fb in zip(sa.frames, sb.frames):
        for name in ("pointcloud.npz", "points.npz"):
            assert (fa.path / name).exists() == (fb.path / name).exists(), fa.path / name
            if not (fa.path / name).exists():
                continue
            da, db = load_npz_safe(fa.path / name), load_npz_safe(fb.path / name)
            assert list(da) == list(db), (fa.path, name)        # the same keys, in order
            for k in da:
                assert da[k].dtype == db[k].dtype and da[k].shape == db[k].shape, (name, k)
                assert np.array_equal(da[k], db[k]), (fa.path, name, k)


def test_import_export_round_trip_self_made(tmp_path):
    src = make_hot_sequence(tmp_path / "src")
    out = tmp_path / "s.h5"
    r = run_capture("import-hot", src, "--out", out)
    assert r.returncode == 0, r.stderr
    with Session(out) as s:
        assert s.attrs["source"] == "hot-import"
        assert len(s.glove) == 5 and len(s.camera) == 5
        assert s.camera.points(0).dtype == np.float64          # HOT points kept as float64
        f0 = load_npz_safe(src / "Frame001" / "pointcloud.npz")
        assert np.array_equal(s.glove.force(0), f0["force"])   # force kept exactly
        assert s.glove.raw(0).dtype == np.uint16
        # pc_ply identical in all frames: stored once
        assert s.f["hot/pointcloud/pc_ply/data"].shape == (500, 3)
        _, _, skew = s.pair_indices(0.001)
        assert len(skew) == 5 and not skew.any()
    r = run_capture("export", out, "--hot", tmp_path / "back")
    assert r.returncode == 0, r.stderr
    back = tmp_path / "back" / "007" / "mug03" / "Sequence002" / "Depth004"
    assert_same_sequence(src, back)
    assert (tmp_path / "back" / "007" / "train.lst").read_text().split() == ["mug03-Sequence002-Depth004"]
    # exporting again into the same place refuses to overwrite
    assert_one_line_error(run_capture("export", out, "--hot", tmp_path / "back"))


def test_import_all_and_bad_inputs(tmp_path):
    make_hot_sequence(tmp_path / "root", n=2, seed=1)
    other = make_hot_sequence(tmp_path / "tmp2", n=3, seed=2)
    target = tmp_path / "root" / "007" / "mug03" / "Sequence003"
    other.parent.rename(target)
    r = run_capture("import-hot", tmp_path / "root", "--all", "--out", tmp_path / "many")
    assert r.returncode == 0, r.stderr
    files = sorted(p.name for p in (tmp_path / "many").glob("*.h5"))
    assert files == ["mug03-Sequence002-Depth004.h5", "mug03-Sequence003-Depth004.h5"]
    # a root with two sequences without --all
    assert_one_line_error(run_capture("import-hot", tmp_path / "root", "--out", tmp_path / "x.h5"))
    assert_one_line_error(run_capture("import-hot", tmp_path / "nope", "--out", tmp_path / "x.h5"))
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_one_line_error(run_capture("import-hot", empty, "--out", tmp_path / "x.h5"))
    # a corrupt npz
    bad = make_hot_sequence(tmp_path / "bad", n=2, seed=3)
    (bad / "Frame002" / "pointcloud.npz").write_bytes(b"PK\x03\x04garbage")
    r = run_capture("import-hot", bad, "--out", tmp_path / "bad.h5")
    assert_one_line_error(r)
    assert not (tmp_path / "bad.h5").exists() and not (tmp_path / "bad.h5.partial").exists()
    # existing output is never overwritten
    (tmp_path / "exists.h5").write_bytes(b"keep")
    ok = make_hot_sequence(tmp_path / "ok", n=1)
    assert_one_line_error(run_capture("import-hot", ok, "--out", tmp_path / "exists.h5"))
    assert (tmp_path / "exists.h5").read_bytes() == b"keep"


def test_hot_sample_round_trip(hot_sample_seq, tmp_path):
    out = tmp_path / "sample.h5"
    r = run_capture("import-hot", hot_sample_seq, "--out", out, timeout=120)
    assert r.returncode == 0, r.stderr
    with Session(out) as s:
        assert len(s.camera) == len(HotSequence(hot_sample_seq))
        scale = float(s.f["hot"].attrs["norm_scale_m"])
        assert abs(scale - 0.178494) < 1e-4               # docs/hot-format: s = 0.178494 m
    r = run_capture("export", out, "--hot", tmp_path / "back", timeout=120)
    assert r.returncode == 0, r.stderr
    back = tmp_path / "back" / "000" / "bottle05" / "Sequence001" / "Depth013"
    assert_same_sequence(hot_sample_seq, back)
    # the split list byte for byte as the sample's (one name per line, no final newline)
    src_lst = hot_sample_seq.parent.parent.parent / "train.lst"
    assert (tmp_path / "back" / "000" / "train.lst").read_bytes() == src_lst.read_bytes()
    info = json.loads(run_capture("info", out, "--json").stdout)
    assert info["streams"]["glove"]["frames"] == 16


def test_export_open3d(tmp_path):
    import cv2

    r = run_capture("record", "--camera", "synthetic:30", "--duration", 1.0, "--quiet",
                    "--out", tmp_path / "d.h5")
    assert r.returncode == 0, r.stderr
    r = run_capture("export", tmp_path / "d.h5", "--open3d", tmp_path / "o3d")
    assert r.returncode == 0, r.stderr
    with Session(tmp_path / "d.h5") as s:
        n = len(s.camera)
        d5 = s.camera.depth(min(5, n - 1))
        K = s.camera.intrinsics
    pngs = sorted((tmp_path / "o3d" / "depth").glob("*.png"))
    assert len(pngs) == n
    img = cv2.imread(str(pngs[min(5, n - 1)]), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and np.array_equal(img, d5)
    intr = json.loads((tmp_path / "o3d" / "camera_intrinsic.json").read_text())
    assert intr["width"] == K.width and intr["intrinsic_matrix"][0] == K.fx
    assert intr["intrinsic_matrix"][6:8] == [K.cx, K.cy]
    cfg = json.loads((tmp_path / "o3d" / "config.json").read_text())
    assert cfg["depth_scale"] == 1000.0
    import open3d as o3d   # a declared dependency: a broken install must fail, not pass

    pin = o3d.io.read_pinhole_camera_intrinsic(str(tmp_path / "o3d" / "camera_intrinsic.json"))
    assert pin.width == K.width and abs(pin.intrinsic_matrix[0, 0] - K.fx) < 1e-9
    # a point-cloud session cannot go to Open3D's depth layout
    src = make_hot_sequence(tmp_path / "h", n=1)
    assert run_capture("import-hot", src, "--out", tmp_path / "p.h5").returncode == 0
    assert_one_line_error(run_capture("export", tmp_path / "p.h5", "--open3d", tmp_path / "o2"))


def test_live_depth_export_uses_the_drivers_back_projection(tmp_path):
    """A live depth session exported to HOT: each frame's points are exactly
    drivers.pointcloud.depth_to_points of the stored depth (the one back-projection that the
    reader's points_camera, the GUI and the extrinsics use too), in camera-frame metres."""
    from drivers.camera import Intrinsics
    from drivers.pointcloud import depth_to_points
    from sessions.hot_io import export_hot
    from sessions.writer import SessionWriter

    K = Intrinsics(width=64, height=40, fx=51.3, fy=52.7, cx=31.2, cy=20.6)
    rng = np.random.default_rng(1)
    depth = rng.integers(300, 4000, (3, 40, 64)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.3] = 0            # pixels without depth are dropped
    t = 1_000_000_000 + np.arange(3, dtype=np.int64) * 33_000_000
    w = SessionWriter(tmp_path / "d.h5", camera_kind="depth", depth_shape=(40, 64),
                      intrinsics=K.to_dict())
    w.append_glove(np.full((3, 24, 48), 100, np.uint16), t, np.arange(3))
    w.append_depth(depth, t, t, np.arange(3))
    w.close()
    seq = export_hot(tmp_path / "d.h5", tmp_path / "hot")
    frames = HotSequence(seq).frames
    assert len(frames) == 3
    with Session(tmp_path / "d.h5") as s:
        for i, fr in enumerate(frames):
            pts = fr.pointcloud()["points"]
            ref = depth_to_points(depth[i], K)
            assert pts.dtype == np.float32 and len(pts) == np.count_nonzero(depth[i])
            assert np.array_equal(pts, ref)
            assert np.array_equal(pts, s.camera.points_camera(i))
            # a pixel's z is its depth in metres (float32)
            v, u = np.nonzero(depth[i])
            np.testing.assert_allclose(pts[:, 2], depth[i][v, u] / 1000.0, rtol=1e-6)
            np.testing.assert_allclose(pts[:, 0], (u - K.cx) / K.fx * pts[:, 2], rtol=1e-5,
                                       atol=1e-7)


def test_a_failed_hot_export_leaves_nothing_behind_and_a_retry_works(tmp_path, monkeypatch):
    """A full disk (the write itself fails: the lowest layer, replaced here) in the middle of
    an export removes the half-written sequence, so that the retry is not refused."""
    import errno

    import sessions.hot_io as H
    from sessions.hot_io import export_hot, import_hot

    src = make_hot_sequence(tmp_path / "src")
    sess = import_hot(src, tmp_path / "s.h5")
    real, calls = H.write_frame, []

    def full_after_two(*a, **k):
        calls.append(1)
        if len(calls) > 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(*a, **k)
    monkeypatch.setattr(H, "write_frame", full_after_two)
    with pytest.raises(OSError, match="No space left"):
        export_hot(sess, tmp_path / "out")
    assert not [p for p in (tmp_path / "out").rglob("Frame*")]
    monkeypatch.setattr(H, "write_frame", real)
    seq = export_hot(sess, tmp_path / "out")
    assert_same_sequence(src, seq)


def test_live_export_writes_what_hot_holds(tmp_path):
    """A live recording's HOT frames hold what real HOT frames hold: measured points only (no
    pixel without depth, no non-finite or zero-padding row), compressed archives, and float32
    (camera metres) rather than the session's float64; readable by HotSequence and import-hot."""
    import zipfile

    from drivers.camera import Intrinsics
    from drivers.pointcloud import depth_to_points
    from drivers.synthetic_depth import hand_scene, render_depth_mm
    from sessions.hot_io import export_hot, import_hot
    from sessions.writer import SessionWriter

    K = Intrinsics(width=640, height=400, fx=400.0, fy=400.0, cx=319.5, cy=199.5)
    depth = np.stack([render_depth_mm(K, hand_scene(K), noise_mm=1.0,
                                      rng=np.random.default_rng(i)) for i in range(3)])
    depth[1, ::3] = 0                                   # a third of the rows without depth
    t = 1_000_000_000 + np.arange(3, dtype=np.int64) * 33_000_000
    w = SessionWriter(tmp_path / "d.h5", camera_kind="depth", depth_shape=depth.shape[1:],
                      intrinsics=K.to_dict())
    w.append_glove(np.full((3, 24, 48), 100, np.uint16), t, np.arange(3))
    w.append_depth(depth, t, t, np.arange(3))
    w.close()
    seq = export_hot(tmp_path / "d.h5", tmp_path / "hot")
    for i, fr in enumerate(HotSequence(seq).frames):
        path = fr.path / "pointcloud.npz"
        pts = fr.pointcloud()["points"]
        assert pts.dtype == np.float32 and np.array_equal(pts, depth_to_points(depth[i], K))
        with zipfile.ZipFile(path) as z:
            assert {e.compress_type for e in z.infolist()} == {zipfile.ZIP_DEFLATED}
        # 640 x 400 at 12 bytes a point is 3.07 MB uncompressed; deflated well under half
        assert path.stat().st_size < 0.5 * pts.nbytes, (path.stat().st_size, pts.nbytes)

    # a stored float64 cloud with a non-finite row and a prepared cloud's zero padding
    cloud = np.random.default_rng(0).uniform([-0.2, -0.2, 0.3], [0.2, 0.2, 0.9], (50, 3))
    cloud[7] = np.nan
    cloud[40:] = 0.0
    w = SessionWriter(tmp_path / "p.h5", camera_kind="points", points_dtype="float64")
    w.append_glove(np.full((1, 24, 48), 100, np.uint16), t[:1], [0])
    w.append_points([cloud], t[:1], t[:1], [0])
    w.close()
    seq = export_hot(tmp_path / "p.h5", tmp_path / "hot2")
    pts = HotSequence(seq)[0].pointcloud()["points"]
    keep = np.r_[0:7, 8:40]
    assert pts.dtype == np.float32 and np.array_equal(pts, cloud[keep].astype(np.float32))
    # our own import reads the export back (points kept exactly, dtype included)
    sess = import_hot(seq, tmp_path / "back.h5")
    with Session(sess) as s:
        assert np.array_equal(s.camera.points(0), pts) and s.camera.points(0).dtype == np.float32


@pytest.mark.parametrize("text", ["a\nb", "a\nb\n", "a\r\nb\r\n", "\na\n\n b \n\n"])
def test_export_adds_its_name_to_an_existing_split_list(tmp_path, text):
    """The list is rewritten in the real sample's format (one name per line, no final newline):
    a list ending with or without a newline (or CRLF) never glues the new name to its last one,
    and a name already listed is not added twice."""
    from drivers.hot import read_split
    from sessions.hot_io import export_hot, import_hot

    sess = import_hot(make_hot_sequence(tmp_path / "src", n=1), tmp_path / "s.h5")
    lst = tmp_path / "out" / "007" / "train.lst"
    lst.parent.mkdir(parents=True)
    lst.write_bytes(text.encode())
    assert read_split(lst) == ["a", "b"]
    export_hot(sess, tmp_path / "out")
    assert lst.read_bytes() == b"a\nb\nmug03-Sequence002-Depth004"
    assert (tmp_path / "out" / "007" / "val.lst").read_bytes() == b""
    lst2 = tmp_path / "out2" / "007" / "train.lst"
    lst2.parent.mkdir(parents=True)
    lst2.write_bytes(text.replace("b", "mug03-Sequence002-Depth004").encode())
    export_hot(sess, tmp_path / "out2")
    assert lst2.read_bytes() == b"a\nmug03-Sequence002-Depth004"


def test_a_file_that_is_not_an_npz_says_so_and_a_pickle_is_never_loaded(tmp_path):
    import pickle

    from drivers.errors import HotFormatError

    junk = tmp_path / "pointcloud.npz"
    junk.write_bytes(b"not an archive")
    with pytest.raises(HotFormatError, match=r"is not an \.npz archive$"):
        load_npz_safe(junk)
    flag = tmp_path / "ran"
    pickled = tmp_path / "points.npz"

    class Boom:                     # unpickling it would create the flag file
        def __reduce__(self):
            return (open, (str(flag), "w"))
    pickled.write_bytes(pickle.dumps(Boom()))
    with pytest.raises(HotFormatError, match="pickled data, which is never loaded"):
        load_npz_safe(pickled)
    assert not flag.exists()
