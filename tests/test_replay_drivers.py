"""Replay and synthetic drivers: same device interface as the real ones."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.camera import DepthFrame, PointFrame
from drivers.device import DeviceNotFound, DeviceState, EndOfStream
from drivers.glove_convert import default_calibration
from drivers.hot import HotSequence
from drivers.replay import SyntheticCamera
from sessions.replay import ReplayCamera, ReplayGlove
from sessions.sources import open_camera
from helpers.hot_data import make_hot_sequence


def _drain(dev, timeout=10.0):
    out = []
    while True:
        try:
            out.append(dev.read(timeout=timeout))
        except EndOfStream:
            return out


def test_replay_hot_camera_and_glove(tmp_path):
    seq_dir = make_hot_sequence(tmp_path, n=4)
    seq = HotSequence(seq_dir)
    with ReplayCamera(seq_dir, rate_hz=200) as cam:
        cam.start()
        frames = _drain(cam)
        assert cam.state is DeviceState.FINISHED
    assert len(frames) == 4 and all(isinstance(f, PointFrame) for f in frames)
    assert [f.seq for f in frames] == [0, 1, 2, 3]
    assert frames[0].frame == "hot_normalised"
    assert np.array_equal(frames[2].points, seq[2].pointcloud()["points"].astype(np.float32))
    assert all(b.t_host_ns > a.t_host_ns for a, b in zip(frames, frames[1:]))
    calib = default_calibration()
    with ReplayGlove(seq_dir, rate_hz=200, calibration=calib) as g:
        g.start()
        gf = _drain(g)
    assert len(gf) == 4
    from drivers.hot import FORCE_UNITS_PER_HOT
    # served as the newtons a glove would read (HOT x FORCE_UNITS_PER_HOT) ...
    assert np.array_equal(gf[1].raw, calib.raw_from_force(seq[1].force() * FORCE_UNITS_PER_HOT))
    # ... so the round trip through the calibration gives the HOT force back up to ADC
    # quantisation (under 10 %, docs/simulator.md) once divided again
    f_back = calib.force(gf[1].raw) / FORCE_UNITS_PER_HOT
    f = seq[1].force()
    on = f > 1e-3
    assert np.abs(f_back - f).max() < 0.01 and np.all(np.abs(f_back[on] - f[on]) <= 0.1 * f[on])


def test_replay_loop_and_root_dir(tmp_path):
    seq_dir = make_hot_sequence(tmp_path, n=2)
    cam = ReplayCamera(tmp_path, rate_hz=100, loop=True)     # a root holding one sequence
    cam.start()
    got = [cam.read(timeout=5) for _ in range(5)]
    cam.close()
    assert [f.seq for f in got] == [0, 1, 2, 3, 4]
    assert np.array_equal(got[2].points, got[0].points)
    assert len(HotSequence(seq_dir)) == 2


def test_replay_session_depth(tmp_path):
    from sessions import Recorder, RecorderConfig, Session

    out = tmp_path / "d.h5"
    rec = Recorder(out, camera=SyntheticCamera(fps=50, width=80, height=50, cycle=3, frames=12),
                   config=RecorderConfig()).start()
    assert rec.wait(20) and rec.error is None
    with Session(out) as s:
        depth = s.camera.depth()
        tdev = s.camera.t_device_ns
    with ReplayCamera(out) as cam:     # recorded timing
        cam.start()
        frames = _drain(cam)
    assert len(frames) == 12 and all(isinstance(f, DepthFrame) for f in frames)
    assert np.array_equal(np.stack([f.depth for f in frames]), depth)
    assert [f.t_device_ns for f in frames] == tdev.tolist()
    assert frames[0].intrinsics.width == 80


def test_open_camera_specs(tmp_path):
    assert open_camera("none") is None and open_camera(None) is None
    cam = open_camera("synthetic:15")
    assert isinstance(cam, SyntheticCamera) and cam.fps == 15
    with pytest.raises(ValueError):
        open_camera("webcam")
    with pytest.raises(ValueError):
        open_camera("synthetic:fast")
    with pytest.raises(DeviceNotFound):
        open_camera(f"replay:{tmp_path / 'nothing'}")
    (tmp_path / "x.png").write_bytes(b"\x89PNG....")
    with pytest.raises(DeviceNotFound):
        open_camera(f"replay:{tmp_path / 'x.png'}").open()
    with pytest.raises(DeviceNotFound):
        ReplayGlove(tmp_path).open()               # a directory with no sequence


def test_synthetic_camera_scene():
    cam = SyntheticCamera(fps=100, frames=3, cycle=3)
    cam.start()
    frames = _drain(cam)
    cam.close()
    assert len(frames) == 3
    d = frames[0].depth
    assert d.shape == (400, 640) and d.dtype == np.uint16
    valid = d[d > 0]
    assert 400 < valid.min() < 500 and 880 < np.median(valid) < 920   # sphere in front of the wall
    assert not np.array_equal(frames[0].depth, frames[1].depth)       # it moves
