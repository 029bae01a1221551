"""Camera extrinsics (calib/extrinsics.py) and the glove <-> camera time offset
(calib/time_sync.py) on synthetic data with known answers; the extrinsics / time-offset files
(calib/files.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from calib.extrinsics import (_FLIP, BoardSpec, ExtrinsicsError, board_extrinsics, detect_board,
                              plane_error, plane_extrinsics, pose_error)
from calib.files import CalibrationError, Extrinsics, TimeOffset, load_any
from calib.time_sync import (SyncError, estimate_offset, estimate_sync, force_activity,
                             hand_height_above_table, proximity_signal)

import cv2  # noqa: E402
from helpers.boards import K, render_board  # noqa: E402

SPEC = BoardSpec("charuco", 5, 7, 0.04, 0.03, "DICT_5X5_100")


@pytest.mark.parametrize("rvec,tvec", [
    ((0.35, -0.2, 0.1), (-0.08, -0.1, 0.6)),
    ((-0.5, 0.3, 1.2), (0.02, -0.12, 0.55)),
    ((0.1, 0.6, -0.4), (-0.1, -0.05, 0.7)),
])
def test_board_pose_recovered(rvec, tvec):
    img, T_true = render_board(SPEC, rvec, np.array(tvec))
    ext = board_extrinsics(img, SPEC, K)
    dt, dang = pose_error(ext.T_world_camera, T_true)
    assert dt < 0.002 and dang < 0.5, (dt, dang)
    assert ext.residual["reprojection_px"] < 1.0
    # The world frame puts the camera above the table (z up) and the board plane at z = 0.
    cam_in_world = ext.T_world_camera[:3, 3]
    assert cam_in_world[2] > 0.3
    corners = SPEC.charuco().getChessboardCorners() @ np.diag([1, -1, -1])
    assert np.abs(corners[:, 2]).max() == 0


def test_checkerboard_pose_recovered():
    spec = BoardSpec.parse("checkerboard:9x6:0.025")
    ppm, margin = 4000.0, 40
    board = cv2.GaussianBlur(spec.render(ppm, margin_px=margin), (0, 0), 0.8)
    # board frame (origin: first inner corner) metres -> rendered pixel
    off = margin + round(spec.square_m * ppm) - 0.5
    A = np.array([[ppm, 0, off], [0, ppm, off], [0, 0, 1]])
    for rvec, tvec in [((0.35, -0.2, 0.1), (-0.1, -0.08, 0.6)), ((-0.4, 0.3, 0.5), (0.05, -0.1, 0.55))]:
        R, _ = cv2.Rodrigues(np.array(rvec))
        H = K @ np.column_stack([R[:, 0], R[:, 1], tvec]) @ np.linalg.inv(A)
        img = cv2.warpPerspective(board, H, (1280, 800), flags=cv2.INTER_LINEAR, borderValue=128)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, tvec
        ext = board_extrinsics(img, spec, K)
        dt, dang = pose_error(ext.T_world_camera, _FLIP @ np.linalg.inv(T))
        assert dt < 0.002 and dang < 0.5 and ext.method == "checkerboard"


def test_board_not_found():
    blank = np.full((800, 1280), 128, np.uint8)
    with pytest.raises(ExtrinsicsError, match="no ChArUco board found"):
        board_extrinsics(blank, SPEC, K)
    # A board of another dictionary is not "found" as this one.
    other = BoardSpec("charuco", 5, 7, 0.04, 0.03, "DICT_4X4_50")
    img, _ = render_board(other, (0.2, 0.1, 0.0), np.array([-0.08, -0.1, 0.6]))
    with pytest.raises(ExtrinsicsError):
        detect_board(img, SPEC)
    with pytest.raises(ExtrinsicsError, match="checkerboard"):
        board_extrinsics(blank, BoardSpec.parse("checkerboard:9x6:0.025"), K)


@pytest.mark.parametrize("text", ["charuco:5x7", "charuco:5x7:0.04:0.05", "wood:3x3:0.1",
                                  "charuco:5x7:0.04:0.03:DICT_NOPE"])
def test_bad_board_spec(text):
    with pytest.raises(ExtrinsicsError):
        BoardSpec.parse(text)


def table_cloud(n_true, d_true, rng, n=40000, noise=0.002, outliers=0.3):
    """Points of a table plane n.p + d = 0 (camera frame) with depth noise, plus objects and a
    hand above it (``outliers`` of the points)."""
    n_true = np.asarray(n_true, float) / np.linalg.norm(n_true)
    a = np.cross(n_true, [1.0, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n_true, a)
    foot = -d_true * n_true
    m = int(n * (1 - outliers))
    uv = rng.uniform(-0.5, 0.5, (m, 2))
    pts = foot + uv[:, :1] * a + uv[:, 1:] * b + rng.normal(0, noise, (m, 1)) * n_true
    k = n - m
    blob = foot + rng.uniform(-0.2, 0.2, (k, 1)) * a + rng.uniform(-0.2, 0.2, (k, 1)) * b \
        + rng.uniform(0.01, 0.25, (k, 1)) * n_true           # objects / hand above the table
    return np.concatenate([pts, blob])


@pytest.mark.parametrize("n_true,d_true", [((0.0, -0.6, -0.8), 0.75), ((0.2, -0.9, -0.4), 0.5)])
def test_table_plane_recovered(n_true, d_true):
    rng = np.random.default_rng(2)
    pts = table_cloud(n_true, d_true, rng)
    ext = plane_extrinsics(pts)
    dh, dang = plane_error(ext.T_world_camera, n_true, d_true)
    assert dh < 0.002 and dang < 0.5, (dh, dang)
    assert ext.residual["plane_rms_m"] < 0.004
    # Table points land at world z ~ 0, the objects above it.
    z = ext.to_world(pts)[:, 2]
    assert np.abs(np.median(z[: int(0.7 * len(z))])) < 0.001
    assert np.all(z[int(0.7 * len(z)):] > 0.005)


def test_no_table_plane():
    rng = np.random.default_rng(0)
    with pytest.raises(ExtrinsicsError, match="no table plane"):
        plane_extrinsics(rng.uniform(-1, 1, (5000, 3)) + [0, 0, 2])
    with pytest.raises(ExtrinsicsError, match="at least 100 points"):
        plane_extrinsics(np.zeros((10, 3)))


def test_extrinsics_and_time_offset_files(tmp_path):
    rng = np.random.default_rng(1)
    ext = plane_extrinsics(table_cloud((0, -0.6, -0.8), 0.7, rng, n=5000))
    p = tmp_path / "e.json"
    ext.save(p)
    back = Extrinsics.load(p)
    np.testing.assert_allclose(back.T_world_camera, ext.T_world_camera)
    assert isinstance(load_any(p), Extrinsics)
    doc = json.loads(p.read_text())
    assert doc["format"] == "vitam-extrinsics" and doc["version"] == "1.0"
    doc["T_world_camera"][0][0] = 3.0
    p.write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match="not a rigid"):
        Extrinsics.load(p)
    doc["version"] = "2.0"
    p.write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match="version 2.0"):
        Extrinsics.load(p)

    to = TimeOffset(12_345_678, 40.0, 1_000_000_000)
    q = tmp_path / "t.json"
    to.save(q)
    back = load_any(q)
    assert isinstance(back, TimeOffset) and back.offset_ns == 12_345_678
    t = np.array([1_000_000_000, 11_000_000_000])
    np.testing.assert_array_equal(back.glove_to_camera(t) - t, [12_345_678, 12_345_678 + 400_000])
    q.write_text("{not json")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        TimeOffset.load(q)


def test_atomic_write_leaves_no_partial_file(tmp_path):
    from calib.files import atomic_write_text

    p = tmp_path / "cal.json"
    atomic_write_text(p, "old")
    with pytest.raises(TypeError):
        atomic_write_text(p, 12345)           # fails while writing
    assert p.read_text() == "old"             # the previous file is intact ...
    assert sorted(x.name for x in tmp_path.iterdir()) == ["cal.json"]   # ... and no temp left
    with pytest.raises(OSError):
        atomic_write_text(tmp_path / "missing" / "x.json", "text")


# ---- time offset ------------------------------------------------------------------------------
def tap_streams(offset_s, rng, T=30.0, ntaps=6, drift_ppm=0.0, glove_hz=40.0, cam_hz=30.0):
    """A fingertip tapping the table: distance to the table (camera, 30 Hz, 1.5 mm noise) and
    total force (glove, 40 Hz with 2 ms timestamp jitter). The glove clock runs ``offset_s``
    early (t_glove = t_true - offset - drift (t_true)); camera time is the true time."""
    taps = np.linspace(2, T - 3, ntaps) + rng.uniform(-0.5, 0.5, ntaps)
    dur = rng.uniform(0.15, 0.5, ntaps)

    def dist(t):
        d = np.full_like(t, 0.06)
        for s, du in zip(taps, dur):
            down = (t < s) & (t > s - 0.4)
            d = np.where(down, np.minimum(d, 0.06 * (s - t) / 0.4), d)
            d = np.where((t >= s) & (t <= s + du), 0.0, d)
            up = (t > s + du) & (t < s + du + 0.4)
            d = np.where(up, np.minimum(d, 0.06 * (t - s - du) / 0.4), d)
        return d

    def force(t):
        f = np.zeros_like(t)
        for s, du in zip(taps, dur):
            f += 20 * np.clip((t - s) / 0.05, 0, 1) * np.clip((s + du - t) / 0.05, 0, 1)
        return f

    tg_true = np.arange(0, T, 1 / glove_hz)
    tg_true = tg_true + rng.normal(0, 0.002, len(tg_true))
    tc = np.arange(0, T, 1 / cam_hz)
    F = force(tg_true) + rng.normal(0, 0.3, len(tg_true))
    D = dist(tc) + rng.normal(0, 0.0015, len(tc))
    tg = tg_true - offset_s - drift_ppm * 1e-6 * tg_true
    return tg, F, tc, D


@pytest.mark.parametrize("offset", [0.137, -0.31, 0.0, 0.6])
def test_sync_recovers_injected_offset(offset):
    rng = np.random.default_rng(int(abs(offset) * 1000))
    tg, F, tc, D = tap_streams(offset, rng)
    res = estimate_sync(tg, force_activity(F), tc, proximity_signal(D))
    assert abs(res.offset_s - offset) < 0.025          # one glove frame period
    assert res.peak > 0.7 and res.n_events == 6
    # a search wider than the recording (--max-lag 1000) is the whole recording, not "no overlap"
    wide = estimate_sync(tg, force_activity(F), tc, proximity_signal(D), max_lag_s=1000.0)
    assert abs(wide.offset_s - offset) < 0.025


def test_sync_recovers_linear_drift():
    rng = np.random.default_rng(11)
    tg, F, tc, D = tap_streams(0.2, rng, T=180.0, ntaps=16, drift_ppm=1000.0)
    res = estimate_sync(tg, force_activity(F), tc, proximity_signal(D))
    # offset at both ends of the recording within one frame period
    for t_true in (2.0, 170.0):
        t_g = t_true - 0.2 - 1000e-6 * t_true
        assert abs(float(res.at(t_g)) - (0.2 + 1000e-6 * t_true)) < 0.025
    assert res.drift_ppm == pytest.approx(1000.0, rel=0.3)


def test_sync_degenerate_streams():
    rng = np.random.default_rng(0)
    tg, F, tc, D = tap_streams(0.1, rng)
    with pytest.raises(SyncError, match="no press"):
        force_activity(np.zeros_like(F))
    with pytest.raises(SyncError, match="no press seen by the camera"):
        estimate_offset(tg, force_activity(F), tc, np.zeros_like(D))
    with pytest.raises(SyncError, match="do not overlap"):
        estimate_offset(tg, force_activity(F), tc + 1000.0, proximity_signal(D), max_lag_s=1.0)
    # Events that do not match (taps on another schedule) are refused, not "aligned".
    tg2, F2, _, _ = tap_streams(0.1, np.random.default_rng(99), ntaps=3)
    with pytest.raises(SyncError, match="do not match"):
        estimate_sync(tg2, force_activity(F2 + 20 * (np.sin(tg2 * 7) > 0.95)), tc,
                      proximity_signal(D))


def test_hand_height_from_points():
    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.3, 0.3, (3000, 2)), rng.normal(0, 0.0008, 3000)]
    frames = []
    for h in (0.05, 0.02, 0.0):
        hand = np.c_[rng.uniform(-0.02, 0.02, (300, 2)), h + 0.004 + rng.uniform(0, 0.03, 300)]
        frames.append(np.concatenate([table, hand]))
    frames.append(table)
    hts = hand_height_above_table(frames)
    assert hts[0] > hts[1] > hts[2] and abs(hts[2] - 0.001) < 0.002 and np.isnan(hts[3])
    assert proximity_signal(hts)[2] > 0.5 and proximity_signal(hts)[3] == 0.0
