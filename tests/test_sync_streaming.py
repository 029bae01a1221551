"""calibrate sync streams a session's camera clouds (issue 14: a 30-minute session must sync in
bounded memory): memory does not grow with the number of camera frames, and the streamed
estimate is the in-memory one."""
from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from calib.time_sync import camera_contact, hand_height_above_table, sync_streams
from sessions.calibrate import SyncJob, run_time_sync, session_sync_streams
from sessions.reader import open_session

from helpers.tap_session import camera_pose, scene_cloud, tap_profile

TABLE_POINTS, FINGER_POINTS = 1500, 200


def write_long_tap_session(path, offset_s: float, T: float, tap_every_s: float = 4.0, seed=0):
    """Fingertip taps every ``tap_every_s`` on a tilted table (like helpers.tap_session, whose
    writer takes all clouds at once), written in chunks so that the test itself stays small."""
    from drivers.glove_convert import default_calibration
    from drivers.glove_layout import default_layout
    from sessions.writer import SessionWriter, WriterConfig

    rng = np.random.default_rng(seed)
    cal, lay = default_calibration(), default_layout()
    t_on = np.arange(1.5, T - 2.0, tap_every_s) + rng.uniform(-0.3, 0.3)
    dur = rng.uniform(0.2, 0.5, len(t_on))

    contact, height = tap_profile(t_on, dur)
    t0 = 10_000_000_000
    R, cam_pos = camera_pose()
    table = np.c_[rng.uniform(-0.4, 0.4, (TABLE_POINTS, 2)), np.zeros(TABLE_POINTS)]
    cells = lay.cells[lay.region_taxels("index_finger3")]
    w = SessionWriter(path, camera_kind="points", points_frame="camera",
                      config=WriterConfig(swmr=False))
    tg = np.arange(0, T, 0.025)
    for s in range(0, len(tg), 400):
        t = tg[s:s + 400]
        F = np.zeros((len(t), 24, 48))
        F[np.ix_(contact(t), cells[:, 0], cells[:, 1])] = 30.0
        raw = np.clip(np.rint(cal.raw_from_force(F) + rng.normal(0, 1.5, F.shape)), 0, 4095)
        raw = raw.astype(np.uint16)
        raw[:, ~lay.connected] = 0
        w.append_glove(raw, t0 + np.rint((t - offset_s) * 1e9).astype(np.int64),
                       np.arange(s, s + len(t)))
    tc = np.arange(0, T, 1 / 30)
    for s in range(0, len(tc), 100):
        t = tc[s:s + 100]
        clouds = [scene_cloud(rng, table, h, FINGER_POINTS, R, cam_pos) for h in height(t)]
        tcn = t0 + np.rint(t * 1e9).astype(np.int64)
        w.append_points(clouds, tcn, tcn, np.arange(s, s + len(t)))
    w.close(final={})
    return path


def _peak_bytes(fn) -> tuple[int, object]:
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        out = fn()
        return tracemalloc.get_traced_memory()[1] - base, out
    finally:
        tracemalloc.stop()


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    d = tmp_path_factory.mktemp("sync")
    short = write_long_tap_session(d / "short.h5", 0.15, T=20.0)
    long = write_long_tap_session(d / "long.h5", 0.15, T=80.0)
    return short, long


def test_sync_memory_does_not_grow_with_the_session(sessions):
    short, long = sessions
    run_time_sync(SyncJob(short))     # one-off costs (imports, caches) out of the comparison
    peak_short, out_short = _peak_bytes(lambda: run_time_sync(SyncJob(short)))
    peak_long, out_long = _peak_bytes(lambda: run_time_sync(SyncJob(long)))
    extra_frames = int(round((80.0 - 20.0) * 30))                # 1800 more camera frames
    cloud_bytes = (TABLE_POINTS + FINGER_POINTS) * 3 * 8          # one float64 cloud
    # Holding the clouds, the longer session would need >= extra_frames * cloud_bytes (~73 MB)
    # more (the old code grew by ~111 MB); streamed, what grows with the session is per-frame
    # scalars and the glove stream's arrays: well under a quarter of the clouds.
    assert peak_long - peak_short < 0.25 * extra_frames * cloud_bytes, (peak_short, peak_long)
    for out in (out_short, out_long):
        assert out.result.offset_s == pytest.approx(0.15, abs=0.01)


def test_streamed_sync_equals_the_in_memory_one(sessions):
    _, long = sessions
    with open_session(long) as s:
        tg, total, tc, clouds, _ = session_sync_streams(s)
        streamed = sync_streams(tg, total, tc, clouds)
        tg2, total2, tc2, clouds2, _ = session_sync_streams(s)
        listed = list(clouds2)
        assert len(listed) == len(tc2)
        in_memory = sync_streams(tg2, total2, tc2, listed)
    assert streamed.offset_s == in_memory.offset_s
    assert streamed.drift_ppm == in_memory.drift_ppm
    assert streamed.peak == in_memory.peak
    assert streamed.events == in_memory.events
    assert streamed.n_glove_events == in_memory.n_glove_events
    assert streamed.offset_s == pytest.approx(0.15, abs=0.01)


def test_camera_contact_takes_any_iterable_and_reduces_per_frame():
    rng = np.random.default_rng(3)
    # camera frame: the camera looks down +z at a table 0.6 m away; the finger is h above it
    table = np.c_[rng.uniform(-0.3, 0.3, (800, 2)), np.full(800, 0.6)]

    def clouds(n):
        for i in range(n):
            h = 0.0 if i % 10 == 0 else 0.05
            finger = np.c_[rng.uniform(-0.01, 0.01, (100, 2)),
                           0.6 - h - rng.uniform(0.004, 0.01, 100)]
            yield np.concatenate([table, finger])

    listed = list(clouds(30))
    a, ext_a = camera_contact(iter(listed))
    b, ext_b = camera_contact(listed)
    np.testing.assert_array_equal(a, b)
    assert len(a) == 30 and a[0] > 0.5 and a[1] == 0
    np.testing.assert_array_equal(hand_height_above_table(iter(listed)),
                                  hand_height_above_table(listed))


def test_sync_streams_refuses_too_few_clouds_for_the_camera_times():
    from calib.time_sync import SyncError

    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.3, 0.3, (500, 2)), np.full(500, 0.6)]
    with pytest.raises(SyncError, match="camera clouds for"):
        sync_streams(np.arange(10.0), np.arange(10.0), np.arange(5.0), iter([table] * 3))
