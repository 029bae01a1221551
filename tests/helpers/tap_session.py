"""A synthetic tap session for the time-sync tests (CLI and GUI): real HDF5 session files."""
from __future__ import annotations

import numpy as np


def tap_profile(t_on: np.ndarray, dur: np.ndarray):
    """(contact(t), height(t)) of fingertip taps starting at ``t_on`` lasting ``dur`` (s): contact
    is True during a tap; the fingertip height (m) above the table falls at 0.15 m/s to 0
    before each tap and rises after it, at most 0.06 m."""
    def contact(t):
        return np.any((t[:, None] >= t_on) & (t[:, None] <= t_on + dur), axis=1)

    def height(t):
        h = np.full(len(t), 0.06)
        for s, d in zip(t_on, dur):
            h = np.minimum(h, np.where(t < s, 0.15 * (s - t), 0.15 * (t - s - d)).clip(0, 0.06))
            h[(t >= s) & (t <= s + d)] = 0.0
        return h

    return contact, height


def camera_pose() -> tuple[np.ndarray, np.ndarray]:
    """(R, cam_pos): world -> camera rotation and camera position (m) of the tap scenes: 0.6 m
    above the table, looking down, tilted 25 deg about x."""
    a = np.radians(25)
    R = np.array([[1, 0, 0], [0, -np.cos(a), -np.sin(a)], [0, np.sin(a), -np.cos(a)]])
    return R, np.array([0.0, -0.25, 0.6])


def scene_cloud(rng, table: np.ndarray, height: float, finger_points: int, R, cam_pos) -> np.ndarray:
    """One camera-frame cloud (float32, m): the table points plus a fingertip patch ``height``
    above it, with 0.7 mm noise."""
    finger = np.c_[rng.uniform(-0.01, 0.01, (finger_points, 2)),
                   height + rng.uniform(0, 0.02, finger_points)]
    pts = np.concatenate([table, finger]) + rng.normal(0, 0.0007, (len(table) + finger_points, 3))
    return ((pts - cam_pos) @ R).astype(np.float32)


def write_tap_session(path, offset_s, T=12.0, taps=4, seed=0, end_margin=2.5, jitter=0.3,
                      tap_s=(0.2, 0.5), table_points=4000, finger_points=300,
                      zero_unconnected=True):
    """Fingertip taps on a table: glove frames (index_finger3 pressed, raw counts through the
    default calibration) stamped ``offset_s`` early, and camera point clouds (camera 0.6 m
    above a table tilted 25 deg about x, camera frame, metres) at true time.

    ``taps`` start evenly between 1.5 s and ``T - end_margin`` (+- ``jitter`` s) and last
    ``tap_s`` (uniform range) each; ``zero_unconnected`` zeroes the cells no taxel uses, as a
    real glove reports them."""
    from drivers.glove_convert import default_calibration
    from drivers.glove_layout import default_layout
    from sessions.writer import SessionWriter, WriterConfig

    rng = np.random.default_rng(seed)
    cal, lay = default_calibration(), default_layout()
    t_on = np.linspace(1.5, T - end_margin, taps) + rng.uniform(-jitter, jitter, taps)
    dur = rng.uniform(*tap_s, taps)

    contact, height = tap_profile(t_on, dur)
    t0 = 10_000_000_000
    tg = np.arange(0, T, 0.025)
    F = np.zeros((len(tg), 24, 48))
    cells = lay.cells[lay.region_taxels("index_finger3")]
    F[np.ix_(contact(tg), cells[:, 0], cells[:, 1])] = 30.0
    raw = cal.raw_from_force(F).astype(float) + rng.normal(0, 1.5, F.shape)
    raw = np.clip(np.rint(raw), 0, 4095).astype(np.uint16)
    if zero_unconnected:
        raw[:, ~lay.connected] = 0
    tc = np.arange(0, T, 1 / 30)
    R, cam_pos = camera_pose()
    table = np.c_[rng.uniform(-0.4, 0.4, (table_points, 2)), np.zeros(table_points)]
    clouds = [scene_cloud(rng, table, h, finger_points, R, cam_pos) for h in height(tc)]
    w = SessionWriter(path, camera_kind="points", points_frame="camera",
                      config=WriterConfig(swmr=False))
    w.append_glove(raw, t0 + np.rint((tg - offset_s) * 1e9).astype(np.int64), np.arange(len(tg)))
    tcn = t0 + np.rint(tc * 1e9).astype(np.int64)
    w.append_points(clouds, tcn, tcn, np.arange(len(tc)))
    w.close(final={})
    return path
