"""Session files: write -> read bit-exact, recorder round trip, pairing with a known offset."""
from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.camera import Intrinsics
from sessions import Recorder, RecorderConfig, Session, SessionWriter, WriterConfig, set_time_offset
from sessions.format import SessionFormatError

K = Intrinsics(64, 40, 50.0, 51.0, 31.5, 19.5)


def _write_depth_session(path, n_glove=300, n_cam=90, seed=0, glove_dt=25_000_000,
                         cam_dt=33_333_333, t0=10**12, swmr=False):
    rng = np.random.default_rng(seed)
    raw = rng.integers(0, 4096, (n_glove, 24, 48), dtype=np.uint16)
    tg = t0 + np.arange(n_glove, dtype=np.int64) * glove_dt + rng.integers(0, 1000, n_glove)
    depth = rng.integers(0, 65535, (n_cam, K.height, K.width), dtype=np.uint16)
    tc = t0 + np.arange(n_cam, dtype=np.int64) * cam_dt
    tdev = rng.integers(0, 2**62, n_cam)
    w = SessionWriter(path, camera_kind="depth", depth_shape=(K.height, K.width),
                      intrinsics=K.to_dict(), config=WriterConfig(swmr=swmr))
    for a in range(0, n_glove, 37):         # uneven batches cross chunk borders
        w.append_glove(raw[a:a + 37], tg[a:a + 37], np.arange(a, min(a + 37, n_glove)))
    for a in range(0, n_cam, 7):
        w.append_depth(depth[a:a + 7], tc[a:a + 7], tdev[a:a + 7], np.arange(a, min(a + 7, n_cam)) + 5)
    w.add_events([(t0, "marker", "hello")])
    w.close()
    return raw, tg, depth, tc, tdev


def test_writer_reader_bit_exact_depth(tmp_path):
    p = tmp_path / "d.h5"
    raw, tg, depth, tc, tdev = _write_depth_session(p)
    with Session(p) as s:
        assert s.state == "closed"
        assert len(s.glove) == len(raw) and len(s.camera) == len(depth)
        assert np.array_equal(s.glove.raw(), raw)
        assert np.array_equal(s.glove.t_host_ns, tg)
        assert np.array_equal(s.glove.seq, np.arange(len(raw)))
        assert np.array_equal(s.camera.depth(), depth)
        assert np.array_equal(s.camera.t_host_ns, tc)
        assert np.array_equal(s.camera.t_device_ns, tdev)
        assert np.array_equal(s.camera.seq, np.arange(len(depth)) + 5)
        assert s.camera.intrinsics == K
        # random access
        for i in (0, 17, 89, -1):
            assert np.array_equal(s.camera.depth(i), depth[i])
            assert np.array_equal(s.glove.frame(i).raw, raw[i])
        assert np.array_equal(s.glove.raw([5, 3, 5]), raw[[5, 3, 5]])
        fr = s.camera.frame(3)
        assert fr.t_host_ns == tc[3] and fr.t_device_ns == tdev[3] and fr.seq == 8
        assert [e.detail for e in s.events if e.kind == "marker"] == ["hello"]
        with pytest.raises(IndexError):
            s.glove.raw(len(raw))
        # forces derive from the stored calibration
        assert np.allclose(s.glove.force(4), s.glove.calibration.force(raw[4]))


def test_writer_reader_bit_exact_points(tmp_path):
    p = tmp_path / "p.h5"
    rng = np.random.default_rng(1)
    clouds = [rng.normal(size=(int(n), 3)).astype(np.float32) for n in rng.integers(0, 5000, 40)]
    clouds[3] = np.zeros((0, 3), np.float32)    # an empty frame is a frame too
    t = np.arange(40, dtype=np.int64) * 10**7
    w = SessionWriter(p, glove=False, camera_kind="points", config=WriterConfig(swmr=True))
    for a in range(0, 40, 6):
        w.append_points(clouds[a:a + 6], t[a:a + 6], t[a:a + 6] + 1, np.arange(a, min(40, a + 6)))
    w.close()
    with Session(p) as s:
        assert s.glove is None and s.camera.kind == "points" and len(s.camera) == 40
        for i, c in enumerate(clouds):
            got = s.camera.points(i)
            assert got.dtype == np.float32 and np.array_equal(got, c)
        assert np.array_equal(s.camera.t_device_ns, t + 1)


def test_recorder_round_trip_bit_exact(tmp_path):
    """Frames replayed from a session into the Recorder come out bit-exact."""
    from sessions.replay import ReplayCamera, ReplayGlove

    class Tap:
        """Keeps what the device published (the recorder must store exactly that)."""

        def _publish(self, frame):
            self.published.append(frame)
            super()._publish(frame)

    class TapGlove(Tap, ReplayGlove):
        published: list = []

    class TapCamera(Tap, ReplayCamera):
        published: list = []

    src = tmp_path / "src.h5"
    raw, _, depth, _, tdev = _write_depth_session(src, n_glove=80, n_cam=30)
    g = TapGlove(src, rate_hz=200)
    c = TapCamera(src, rate_hz=100)
    out = tmp_path / "rec" / "out.h5"
    rec = Recorder(out, g, c, metadata={"subject": "s1", "object": "cube", "task": "t"}).start()
    rec.marker("mid")
    assert rec.wait(30), "recorder did not finish when the replay ended"
    assert rec.error is None
    assert rec.result_path == out and out.exists()
    assert not (tmp_path / "rec" / "out.h5.partial").exists()
    st = rec.status()
    assert st.state == "stopped" and st.streams["glove"].frames == 80
    with Session(out) as s:
        assert np.array_equal(s.glove.raw(), raw)
        assert np.array_equal(s.camera.depth(), depth)
        assert np.array_equal(s.camera.t_device_ns, tdev)       # device time survives replay
        assert np.all(np.diff(s.glove.t_host_ns) > 0)
        assert s.glove.t_host_ns.tolist() == [f.t_host_ns for f in TapGlove.published]
        assert s.glove.seq.tolist() == [f.seq for f in TapGlove.published]
        assert s.camera.t_host_ns.tolist() == [f.t_host_ns for f in TapCamera.published]
        assert s.camera.seq.tolist() == [f.seq for f in TapCamera.published]
        assert s.metadata["object"] == "cube"
        kinds = [e.kind for e in s.events]
        assert kinds[0] == "start" and kinds[-1] == "stop" and "marker" in kinds
        assert s.final["frames"] == {"glove": 80, "camera": 30}
        assert "recorder" in s.config and s.devices["camera"]["replay"] == str(src)


def test_live_recording_readable_while_written(tmp_path):
    from drivers.sources import open_glove
    from drivers.glove_patterns import read_stamp
    from drivers.replay import SyntheticCamera
    from drivers.virtual_glove import VirtualGloveConfig

    g = open_glove("emulated", emulator_config=VirtualGloveConfig(rate_hz=100, baudrate=0))
    c = SyntheticCamera(fps=15, width=160, height=100, cycle=4)
    rec = Recorder(tmp_path / "live.h5", g, c, config=RecorderConfig(duration_s=3.0)).start()
    try:
        deadline = time.monotonic() + 10
        while rec.status().streams["glove"].frames < 20 and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.2)   # at least one flush after those frames
        with Session(rec.path) as s:          # the .partial, opened while being written
            assert s.state == "recording"
            n1 = len(s.glove)
            assert n1 >= 20
            time.sleep(1.0)
            s.refresh()
            assert len(s.glove) > n1
            stamps = read_stamp(s.glove.raw())
            assert np.array_equal(stamps, np.arange(len(stamps)))
    finally:
        rec.stop()
    assert rec.error is None
    with Session(tmp_path / "live.h5") as s:
        stamps = read_stamp(s.glove.raw())
        assert np.array_equal(stamps, np.arange(len(stamps))), "glove frames lost or reordered"
        assert len(s.camera) > 10 and s.camera.shape == (100, 160)
        assert s.final["dropped"] == {"glove": 0, "camera": 0}


def test_pairing_with_known_offset(tmp_path):
    """Camera frames at 30 fps, glove at 100 Hz stamped 7.3 ms early: with the offset stored,
    each camera frame pairs with the glove frame taken at its time, with the expected skew."""
    p = tmp_path / "sync.h5"
    t0 = 5 * 10**12
    offset = 7_300_000
    ng, nc = 400, 100
    tg_true = t0 + np.arange(ng, dtype=np.int64) * 10_000_000
    tg = tg_true - offset               # the glove's host stamps are early by `offset`
    rng = np.random.default_rng(3)
    pick = np.sort(rng.choice(np.arange(5, ng - 5), nc, replace=False))
    jitter = rng.integers(-3_000_000, 3_000_000, nc)
    tc = tg_true[pick] + jitter
    w = SessionWriter(p, camera_kind="points", config=WriterConfig(swmr=False))
    w.append_glove(np.zeros((ng, 24, 48), np.uint16), tg, np.arange(ng))
    w.append_points([np.zeros((1, 3), np.float32)] * nc, tc, tc, np.arange(nc))
    w.close()
    set_time_offset(p, offset, source="test")
    with Session(p) as s:
        assert s.time_offset_ns == offset
        cam, gi, skew = s.pair_indices(max_skew_ms=None)
        assert np.array_equal(cam, np.arange(nc))
        assert np.array_equal(gi, pick)
        assert np.array_equal(skew, -jitter)
        # without the offset the pairing is off by one frame for most pairs
        _, gi0, _ = s.pair_indices(max_skew_ms=None, offset_ns=0)
        assert np.mean(gi0 != pick) > 0.4
        # max skew filters
        cam2, _, skew2 = s.pair_indices(max_skew_ms=2.0)
        assert np.array_equal(cam2, np.flatnonzero(np.abs(jitter) <= 2_000_000))
        pairs = list(s.pairs(max_skew_ms=2.0))
        assert [q.camera_index for q in pairs] == cam2.tolist()
        assert all(q.glove.seq == q.glove_index for q in pairs)
        # drift: 100 ppm over 4 s moves the mapping by up to 0.4 ms
        g_d = s.mapped_glove_times(drift_ppm=100.0)
        assert g_d[-1] - (tg[-1] + offset) == round((tg[-1] - tg[0]) * 1e-4)
        assert any(e.kind == "note" and "time_offset_ns" in e.detail for e in s.events)


def test_reader_refuses_bad_files(tmp_path):
    import h5py

    png = tmp_path / "img.h5"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 100)
    with pytest.raises(SessionFormatError, match="PNG"):
        Session(png)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(SessionFormatError, match="not a ViTaM session"):
        Session(other)
    good = tmp_path / "good.h5"
    _write_depth_session(good, n_glove=10, n_cam=3)
    data = good.read_bytes()
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(data[: len(data) // 3])
    with pytest.raises(SessionFormatError):
        s = Session(trunc)
        s.glove.raw()     # if the superblock survived, the data must not
    future = tmp_path / "future.h5"
    future.write_bytes(data)
    with h5py.File(future, "r+") as f:
        f.attrs["format_version"] = "2.0"
    with pytest.raises(SessionFormatError, match="version 2.0 is not supported"):
        Session(future)
    minor = tmp_path / "minor.h5"
    minor.write_bytes(data)
    with h5py.File(minor, "r+") as f:
        f.attrs["format_version"] = "1.7"
    with Session(minor) as s:          # newer minor of our major: readable
        assert len(s.glove) == 10
    with pytest.raises(SessionFormatError, match="no such file"):
        Session(tmp_path / "missing.h5")


def test_recorder_refuses_existing_and_unwritable(tmp_path):
    from drivers.replay import SyntheticCamera

    existing = tmp_path / "x.h5"
    existing.write_bytes(b"keep me")
    with pytest.raises(FileExistsError):
        Recorder(existing, camera=SyntheticCamera(cycle=1)).start()
    assert existing.read_bytes() == b"keep me"
    blocker = tmp_path / "afile"
    blocker.write_text("not a directory")
    with pytest.raises(OSError, match="cannot create directory"):
        Recorder(blocker / "sub" / "y.h5", camera=SyntheticCamera(cycle=1)).start()


def test_recorder_points_round_trip(tmp_path):
    """Point clouds (ragged) through the recorder: bit-exact per frame."""
    from drivers.hot import HotSequence
    from sessions.replay import ReplayCamera
    from helpers.hot_data import make_hot_sequence

    seq_dir = make_hot_sequence(tmp_path / "hot", n=5)
    out = tmp_path / "pts.h5"
    rec = Recorder(out, camera=ReplayCamera(seq_dir, rate_hz=50)).start()
    assert rec.wait(20) and rec.error is None
    seq = HotSequence(seq_dir)
    with Session(out) as s:
        assert s.camera.kind == "points" and len(s.camera) == 5
        assert s.f["camera"].attrs["points_frame"] == "hot_normalised"
        for i in range(5):
            want = seq[i].pointcloud()["points"].astype(np.float32)
            assert np.array_equal(s.camera.points(i), want)
