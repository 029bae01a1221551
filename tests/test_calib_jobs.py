"""The calibration jobs' configs and procedures (calib/tare_job.py, force_job.py,
extrinsics_job.py, sessions/calibrate.py) called as a library: validation with one-line
messages before any device opens, the load plan, and the procedures on real files and the
virtual calibration bench (a real pty)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from calib.devices import collect_frames
from calib.extrinsics import ExtrinsicsError
from calib.extrinsics_job import ExtrinsicsJob, parse_intrinsics
from calib.files import TimeOffset, now_iso
from calib.force_job import ForceJob, run_force
from calib.tare import TareError
from calib.tare_job import TareJob, read_frames_file, run_tare
from calib.time_sync import SyncError, sync_streams
from drivers.errors import CalibrationError
from drivers.glove_convert import GloveCalibration, default_calibration
from drivers.glove_layout import N_REGIONS, default_layout
from helpers.rest_session import rest_frames, write_rest_session
from sessions.calibrate import SyncJob, run_tare as run_tare_any

LAYOUT = default_layout()


def one_line(e: pytest.ExceptionInfo) -> str:
    msg = str(e.value)
    assert msg and "\n" not in msg, msg
    return msg


# ---- tare -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, msg", [
    ({}, "give a glove"),
    ({"glove": "emulated", "recording": "x.npz"}, "not both"),
    ({"glove": "emulated", "seconds": 0}, "--seconds"),
    ({"glove": "emulated", "seconds": float("nan")}, "--seconds"),
    ({"glove": "emulated", "start_s": -1}, "--start"),
    ({"recording": "/nonexistent/rest.npz"}, "no such file"),
    ({"glove": "emulated", "out": "/nonexistent/dir/c.json"}, "does not exist"),
    ({"glove": "emulated", "base": "/nonexistent/base.json"}, "cannot read calibration"),
])
def test_tare_job_refuses_bad_settings(kw, msg):
    with pytest.raises(CalibrationError) as e:
        TareJob(**kw)
    assert msg in one_line(e)


def test_tare_job_base_and_source(tmp_path):
    base = default_calibration()
    base.meta = {"lab": 1}
    p = tmp_path / "base.json"
    base.save(p)
    job = TareJob(glove="/dev/ttyUSB0", base=str(p))
    assert isinstance(job.base, GloveCalibration) and job.base.meta == {"lab": 1}
    assert job.source == "capture calibrate tare --glove /dev/ttyUSB0"
    assert TareJob(glove="emulated").base.blocks == default_calibration().blocks


def test_tare_uses_the_base_rest_levels_and_drift(tmp_path):
    """A region reading 0 everywhere is dead by the base's rest levels (its curves' b), which a
    region-median judgement would miss; the drift settings come from the job."""
    frames = rest_frames(40, dead_region="thumb2")
    out = tmp_path / "c.json"
    outcome = run_tare(TareJob(glove="emulated", drift=True, out=str(out)), frames=frames)
    cells = LAYOUT.cells[LAYOUT.region_taxels("thumb2")]
    assert outcome.calibration.mask[cells[:, 0], cells[:, 1]].all()
    assert set(outcome.result.reasons.values()) == {"dead"}
    saved = GloveCalibration.load(out)
    assert saved.drift["enabled"] is True and saved.source == "capture calibrate tare --glove emulated"
    assert outcome.report()[0] == outcome.result.summary()
    assert len(outcome.report()) == 1 + len(cells)


def test_tare_from_frames_file_and_session(tmp_path):
    frames = rest_frames(60, seed=3)
    npz = tmp_path / "rest.npz"
    np.savez(npz, raw=frames, load=np.array(0.0))
    np.testing.assert_array_equal(read_frames_file(str(npz)), frames)
    a = run_tare(TareJob(recording=str(npz)))
    assert a.result.n_frames == 60 and not a.calibration.mask.any()
    # a session: the frames from --start for --seconds (40 Hz: 1 s from 0.5 s = 40 frames)
    s = write_rest_session(tmp_path / "rest.h5", seconds=3.0, seed=3)
    b = run_tare_any(TareJob(recording=str(s), start_s=0.5, seconds=1.0))
    assert b.result.n_frames == 40
    np.testing.assert_array_equal(b.frames, rest_frames(120, seed=3)[20:60])
    for start, seconds in ((10.0, 1.0), (0.0, 100.0), (2.5, 1.0)):   # past the session's end
        with pytest.raises(TareError) as e:
            run_tare_any(TareJob(recording=str(s), start_s=start, seconds=seconds))
        assert "its glove stream is 3.00 s long" in one_line(e), one_line(e)
    assert run_tare_any(TareJob(recording=str(s), start_s=0.0, seconds=3.0)).result.n_frames == 120
    with pytest.raises(TareError) as e:          # calib alone does not read sessions
        run_tare(TareJob(recording=str(s)))
    assert "neither a frames file (.npz) nor a session (.h5)" in one_line(e)
    # a frames file without a rest step
    loaded = tmp_path / "loaded.npz"
    np.savez(loaded, raw=frames, load=np.array(2.0))
    with pytest.raises(TareError) as e:
        run_tare(TareJob(recording=str(loaded)))
    assert "no rest frames" in one_line(e)


def test_collect_frames_reports_progress_and_cancels():
    from calib.bench import open_bench_glove

    dev = open_bench_glove()
    dev.start()
    try:
        seen = []
        frames = collect_frames(dev, 0.5, progress=seen.append)
        assert frames.shape[1:] == (24, 48) and 10 <= len(frames) <= 30     # 40 Hz
        assert seen == pytest.approx([0.5, 1.0])
        with pytest.raises(TareError) as e:
            collect_frames(dev, 1.0, cancelled=lambda: True)
        assert "cancelled" in one_line(e)
    finally:
        dev.close()


# ---- force ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, msg", [
    ({"glove": "emulated", "loads": (1, 2), "regions": ("pinky9",)}, "unknown region"),
    ({"glove": "emulated", "loads": (1, -2)}, "> 0"),
    ({"glove": "emulated", "loads": (1, float("inf"))}, "> 0"),
    ({"glove": "emulated"}, "give the loads"),
    ({"loads": (1, 2)}, "give --glove"),
    ({"from_files": ("a.npz",), "regions": ("thumb1", "thumb2")}, "at most one --region"),
    ({"from_files": ("a.npz",), "glove": "emulated"}, "replaces --glove"),
    ({"glove": "emulated", "loads": (1,), "seconds": 0}, "--seconds"),
    ({"glove": "emulated", "loads": (1,), "settle_s": -1}, "--settle"),
    ({"glove": "emulated", "loads": (1,), "mode": "curve"}, "--mode"),
    ({"glove": "emulated", "loads": (1, 2, 2)}, "at least 3 distinct loads, got 2"),
    ({"glove": "emulated", "loads": (1,), "out": "/nonexistent/x/c.json"}, "does not exist"),
])
def test_force_job_refuses_bad_settings(kw, msg):
    with pytest.raises(CalibrationError) as e:
        ForceJob(**kw)
    assert msg in one_line(e)


def test_force_plan_rest_first_then_each_load_on_each_region():
    job = ForceJob(glove="emulated", loads=(0.5, 2, 5), regions=("thumb2", "palm_index"))
    plan = job.plan()
    assert [(s.region, s.load) for s in plan] == [
        (None, 0.0), ("thumb2", 0.5), ("thumb2", 2.0), ("thumb2", 5.0),
        ("palm_index", 0.5), ("palm_index", 2.0), ("palm_index", 5.0)]
    assert plan[2].instruction == "place 2 N on thumb2"
    assert len(ForceJob(glove="emulated", loads=(1, 2, 3)).plan()) == 1 + 3 * N_REGIONS
    assert job.source == "capture calibrate force --glove emulated --loads 0.5,2,5"


def test_force_procedure_on_the_bench(tmp_path):
    """The live plan with an operator callback on the bench (a real pty), then the same steps
    refitted from the kept recording give the same curves."""
    asked, said = [], []
    out, rec = tmp_path / "cal.json", tmp_path / "rec.npz"
    job = ForceJob(glove="emulated", loads=(0.003, 0.03, 0.3, 2, 8, 25), regions=("thumb2",),
                   seconds=0.3, settle_s=0.1, out=str(out), save_recording=str(rec))
    res = run_force(job, ask=asked.append, notify=said.append)
    assert asked[0] == "[1/7] remove every load from the glove and keep it still"
    assert asked[-1] == "[7/7] place 25 N on thumb2" and len(asked) == 7
    assert sum("recorded" in line for line in said) == 7 and said[-1] == f"kept the recording in {rec}"
    true = {b.name: b for b in default_calibration().blocks}["1-1"]
    got = {b.name: b for b in GloveCalibration.load(out).blocks}["1-1"]
    for p in "Abkd":
        assert getattr(got, p) == pytest.approx(getattr(true, p), rel=0.02)
    again = run_force(ForceJob(from_files=(str(rec),)))
    assert again.calibration.blocks == res.calibration.blocks
    assert again.calibration.source == f"capture calibrate force --from-files {rec}"
    with pytest.raises(CalibrationError) as e:
        run_force(ForceJob(glove="emulated", loads=(1, 2, 3)))     # live, but nobody to ask
    assert "operator" in one_line(e)


# ---- extrinsics ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, msg", [
    ({}, "exactly one of"),
    ({"camera": "synthetic", "points": "p.npy"}, "exactly one of"),
    ({"image": "b.png"}, "--intrinsics"),
    ({"image": "b.png", "intrinsics": "1,2"}, "bad --intrinsics"),
    ({"image": "b.png", "intrinsics": "900,900,640,400", "board": "charuco:5"}, "bad board"),
    ({"camera": "synthetic", "frames": 0}, "--frames"),
    ({"camera": "synthetic", "method": "guess"}, "--method"),
    ({"points": "p.npy", "plane_threshold_m": 0}, "--plane-threshold"),
    ({"from_file": "e.json"}, "give --write"),
    ({"from_file": "e.json", "write": "s.h5", "out": "x.json"}, "drop --out"),
])
def test_extrinsics_job_refuses_bad_settings(kw, msg):
    with pytest.raises(CalibrationError) as e:
        ExtrinsicsJob(**kw)
    assert msg in one_line(e)


def test_the_cli_offers_the_library_default_board():
    from calib.extrinsics_job import DEFAULT_BOARD
    from capture.commands.calibrate import DEFAULT_BOARD as CLI_DEFAULT   # kept light for --help

    assert CLI_DEFAULT == DEFAULT_BOARD


def test_intrinsics_parse_to_a_camera_matrix():
    K = parse_intrinsics("900,910,640,400")
    np.testing.assert_array_equal(K, [[900, 0, 640], [0, 910, 400], [0, 0, 1]])
    np.testing.assert_array_equal(parse_intrinsics((900, 910, 640, 400)), K)
    with pytest.raises(ExtrinsicsError):
        parse_intrinsics("a,b,c,d")


# ---- time sync ------------------------------------------------------------------------------------
def test_sync_job_refuses_bad_settings(tmp_path):
    with pytest.raises(SyncError) as e:
        SyncJob(tmp_path / "missing.h5")
    assert "no such session file" in one_line(e)
    s = write_rest_session(tmp_path / "s.h5", seconds=0.5)
    for kw in ({"max_lag_s": 0}, {"contact_m": -0.001}):
        with pytest.raises(SyncError) as e:
            SyncJob(s, **kw)
        assert "must be > 0" in one_line(e)
    with pytest.raises(CalibrationError) as e:
        SyncJob(s, extrinsics=tmp_path / "nope.json")
    assert "cannot read extrinsics" in one_line(e)


def test_sync_streams_refuses_empty_streams():
    clouds = [np.zeros((10, 3))]
    with pytest.raises(SyncError, match="no glove frames"):
        sync_streams(np.zeros(0), np.zeros(0), np.zeros(1), clouds)
    with pytest.raises(SyncError, match="no camera frames"):
        sync_streams(np.zeros(3), np.zeros(3), np.zeros(0), [])


def test_created_stamp_is_pinned_by_source_date_epoch(monkeypatch):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")
    assert now_iso() == "1970-01-01T00:00:00+00:00"
    doc = json.loads(TimeOffset(5).dumps())
    assert doc["created"] == "1970-01-01T00:00:00+00:00"
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    with pytest.raises(CalibrationError, match="SOURCE_DATE_EPOCH"):
        now_iso()


def test_extrinsics_job_for_one_input_string(tmp_path):
    pts, img, ext = tmp_path / "c.npy", tmp_path / "b.png", tmp_path / "e.json"
    for p in (pts, img, ext):
        p.write_bytes(b"x")
    assert ExtrinsicsJob.for_input(str(pts)).points == str(pts)
    job = ExtrinsicsJob.for_input(str(img), intrinsics="900,900,640,400")
    assert job.image == str(img) and job.camera is None
    assert ExtrinsicsJob.for_input(str(ext), write="s.h5").from_file == str(ext)
    assert ExtrinsicsJob.for_input("synthetic").camera == "synthetic"
    with pytest.raises(ExtrinsicsError) as e:
        ExtrinsicsJob.for_input("  ")
    assert "camera spec" in one_line(e)
