"""Board-based extrinsics from an OAK (issue 14): `calibrate extrinsics --method board` turns
the OAK's colour stream on, and the board pose is solved with the colour camera's own
intrinsics and distortion (not the depth intrinsics rescaled). The fake OAK's colour camera
sees a rendered ChArUco board through its own lens (other focal length, centre, distortion)."""
from __future__ import annotations

import json
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.extrinsics import BoardSpec, pose_error
from capture.cli import main
from drivers import depthai_adapter as da

sys.path.insert(0, str(Path(__file__).parent))
from helpers.boards import _FLIP  # noqa: E402
from helpers.oak_fake import DIST_COLOR, K_COLOR_NATIVE, FakeHardware, World, make_fake_dai  # noqa: E402

DEV = "18443010C1A2B3C4D5"
SPEC = BoardSpec()
RVEC = np.array([0.25, -0.15, 0.05])
TVEC = np.array([-0.09, -0.13, 0.62])


def seen_board(w: int, h: int, ppm: float = 4000.0) -> tuple[np.ndarray, np.ndarray]:
    """The colour image (BGR) of the board through the fake colour camera at w x h, and the true
    camera -> world transform."""
    K = K_COLOR_NATIVE.scaled(w, h).matrix
    board = cv2.GaussianBlur(SPEC.render(ppm), (0, 0), 0.8)
    R, _ = cv2.Rodrigues(RVEC)
    S = np.array([[1 / ppm, 0, 0.5 / ppm], [0, 1 / ppm, 0.5 / ppm], [0, 0, 1]])
    H = K @ np.column_stack([R[:, 0], R[:, 1], TVEC]) @ S
    ideal = cv2.warpPerspective(board, H, (w, h), flags=cv2.INTER_LINEAR, borderValue=128)
    # through the lens: each distorted pixel shows the ideal image at its undistorted position
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    und = cv2.undistortPoints(np.stack([xs, ys], -1).reshape(-1, 1, 2), K,
                              np.array(DIST_COLOR), P=K).reshape(h, w, 2)
    img = cv2.remap(ideal, und[..., 0], und[..., 1], cv2.INTER_LINEAR, borderValue=128)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, TVEC
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), _FLIP @ np.linalg.inv(T)


@pytest.fixture
def board_oak(monkeypatch):
    cache: dict = {}

    def color_image(w, h, seq):
        if (w, h) not in cache:
            cache[(w, h)] = seen_board(w, h)
        return cache[(w, h)][0]

    hw = FakeHardware(DEV, color_image=color_image)
    fake = make_fake_dai(World(hw))
    monkeypatch.setattr(da, "load_depthai", lambda: fake)
    stop = threading.Event()

    def produce():
        while not stop.is_set():
            if hw.streaming:
                try:
                    hw.emit(1)
                except RuntimeError:
                    pass
            stop.wait(0.03)

    t = threading.Thread(target=produce, daemon=True)
    t.start()
    yield hw, cache
    stop.set()
    t.join(5)


def test_board_method_on_an_oak_uses_the_colour_camera_model(board_oak, tmp_path, capsys):
    hw, cache = board_oak
    out = tmp_path / "extrinsics.json"
    rc = main(["calibrate", "extrinsics", "--camera", f"oak:{DEV}", "--method", "board",
               "--frames", "2", "--oak-color-resolution", "1280x800", "--out", str(out)])
    assert rc == 0, capsys.readouterr()
    assert hw.pipeline.color_size == (1280, 800)            # colour was switched on by itself
    doc = json.loads(out.read_text())
    ext_K = np.array(doc["intrinsics"]["K"])
    assert np.allclose(ext_K, K_COLOR_NATIVE.scaled(1280, 800).matrix)
    assert np.allclose(doc["intrinsics"]["dist"], DIST_COLOR)
    from calib.files import Extrinsics

    ext = Extrinsics.load(out)
    dt, dang = pose_error(ext.T_world_camera, cache[(1280, 800)][1])
    assert dt < 0.003 and dang < 0.3, (dt, dang)
    assert ext.residual["reprojection_px"] < 0.5


def test_board_extrinsics_from_colour_frames_with_their_own_intrinsics(board_oak):
    """The library path the GUI uses: capture_extrinsics with an OAK device."""
    from calib.extrinsics import capture_extrinsics
    from drivers.oak import OakCamera, OakConfig

    hw, cache = board_oak
    cam = OakCamera(OakConfig(device_id=DEV, color=True, color_width=640, color_height=400))
    ext = capture_extrinsics(cam, method="auto", board=SPEC, frames=2)
    assert ext.method == "charuco"
    dt, dang = pose_error(ext.T_world_camera, cache[(640, 400)][1])
    assert dt < 0.006 and dang < 0.6, (dt, dang)
    assert ext.camera["color_intrinsics"]["fx"] == pytest.approx(K_COLOR_NATIVE.fx / 2)
