"""Calibration <-> session integration (format 1.1): camera extrinsics stored in sessions
(record --extrinsics, calibrate extrinsics --write, sessions.set_extrinsics), world-frame points,
refusals through the real CLI; drift-corrected glove forces on read."""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from calib.drift import DriftConfig, drift_corrected_force, enable_drift
from calib.files import Extrinsics
from helpers import REPO, assert_one_line_error, run_capture
from drivers.camera import Intrinsics
from drivers.glove_convert import GloveCalibration, default_calibration, voltage_to_raw
from drivers.glove_layout import default_layout
from drivers.glove_spec import ADC_MAX
from sessions import Session, SessionWriter, WriterConfig, set_extrinsics
from sessions import format as F
from sessions.format import SessionFormatError

K = Intrinsics(16, 12, 20.0, 21.0, 7.5, 5.5)
LAYOUT = default_layout()


def rot(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


def transform(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


# A generic camera pose: tilted, turned, 0.6 m above the table.
T_KNOWN = transform(rot(0, 180 + 25) @ rot(2, 30), [0.1, -0.2, 0.6])


def ext_file(path, T=T_KNOWN, method="charuco"):
    Extrinsics(T, method, {"reprojection_px": 0.25, "corners": 24}, source="test bench").save(path)
    return path


def depth_session(path, n_cam=3, depth=None, with_glove=True, calib=None):
    depth = np.zeros((n_cam, K.height, K.width), np.uint16) if depth is None else depth
    ga = {F.G_CALIB: (calib or default_calibration()).dumps()} if with_glove else {}
    w = SessionWriter(path, glove=with_glove, camera_kind="depth", depth_shape=(K.height, K.width),
                      intrinsics=K.to_dict(), glove_attrs=ga, config=WriterConfig(swmr=False))
    t = 10**12 + np.arange(len(depth), dtype=np.int64) * 33_000_000
    w.append_depth(depth, t, t, np.arange(len(depth)))
    if with_glove:
        w.append_glove(np.full((4, 24, 48), 1000, np.uint16), 10**12 + np.arange(4) * 25_000_000,
                       np.arange(4))
    w.close()
    return path


def digest(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


# ---- extrinsics: round trips ------------------------------------------------------------------
def test_record_extrinsics_and_drift_calib_round_trip(tmp_path):
    """capture record --extrinsics FILE --calib FILE: both snapshotted; info shows them."""
    e = ext_file(tmp_path / "e.json")
    cal = enable_drift(default_calibration(), DriftConfig(time_constant_s=3.0))
    cal.save(tmp_path / "cal.json")
    out = tmp_path / "s.h5"
    r = run_capture("record", "--glove", "emulated", "--camera", "synthetic:20", "--duration", 1.0,
                    "--out", out, "--extrinsics", e, "--calib", tmp_path / "cal.json", "--quiet")
    assert r.returncode == 0, r.stderr
    with Session(out) as s:
        assert s.version == (F.FORMAT_MAJOR, F.FORMAT_MINOR) and F.FORMAT_MINOR >= 1
        ext = s.extrinsics
        assert np.array_equal(ext.T_world_camera, T_KNOWN)        # stored exactly
        assert ext.method == "charuco" and ext.residual["corners"] == 24
        assert ext.source == "test bench" and str(e) in s.extrinsics_source
        assert any(ev.kind == "note" and "extrinsics stored" in ev.detail for ev in s.events)
        # the glove calibration snapshot, drift settings included
        assert s.glove.calibration.dumps() == cal.dumps()
        assert s.glove.drift == DriftConfig(time_constant_s=3.0)
        pw = s.camera.points_world(0)
        pc = s.camera.points_camera(0)
        assert len(pw) == len(pc) > 0
        assert np.allclose(pw, pc @ T_KNOWN[:3, :3].T + T_KNOWN[:3, 3])
    info = json.loads(run_capture("info", out, "--json").stdout)
    assert info["format_version"] == F.FORMAT_VERSION
    assert info["extrinsics"]["method"] == "charuco"
    assert np.array_equal(info["extrinsics"]["T_world_camera"], T_KNOWN)
    text = run_capture("info", out).stdout
    assert "extrinsics charuco" in text and "stored by capture record --extrinsics" in text
    assert run_capture("validate", out).returncode == 0


def test_calibrate_extrinsics_write_round_trip(tmp_path):
    """A real calibration (table plane of a saved cloud) written into a finished session; then
    replaced from a file. Frames untouched, file still sound."""
    s_path = depth_session(tmp_path / "s.h5", depth=np.full((2, K.height, K.width), 700, np.uint16))
    with Session(s_path) as s:
        assert s.extrinsics is None and s.extrinsics_source == ""
        depth0 = s.camera.depth()
        with pytest.raises(SessionFormatError, match="no camera extrinsics"):
            s.camera.points_world(0)
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.4, 0.4, (5000, 2))
    pts = np.c_[xy, np.full(5000, 0.8) + rng.normal(0, 0.001, 5000)]   # a table 0.8 m ahead
    np.save(tmp_path / "p.npy", pts)
    r = run_capture("calibrate", "extrinsics", "--points", tmp_path / "p.npy", "--out",
                    tmp_path / "e.json", "--write", s_path)
    assert r.returncode == 0, r.stderr
    assert f"stored in {s_path}" in r.stdout
    want = Extrinsics.load(tmp_path / "e.json")
    with Session(s_path) as s:
        got = s.extrinsics
        assert got.method == "table-plane"
        assert np.array_equal(got.T_world_camera, want.T_world_camera)
        assert "calibrate extrinsics" in s.extrinsics_source
        assert np.array_equal(s.camera.depth(), depth0)
        # the 0.7 m wall of the depth image lies 0.1 m above the 0.8 m table
        assert np.allclose(s.camera.points_world(1)[:, 2], 0.1, atol=0.003)
    # replace it from an existing file (--session is the same option)
    r = run_capture("calibrate", "extrinsics", "--from-file", ext_file(tmp_path / "e2.json"),
                    "--session", s_path)
    assert r.returncode == 0, r.stderr
    with Session(s_path) as s:
        assert np.array_equal(s.extrinsics.T_world_camera, T_KNOWN)
        notes = [e.detail for e in s.events if e.kind == "note"]
        assert any("extrinsics stored" in n for n in notes)
        assert any("extrinsics replaced" in n for n in notes)
    assert run_capture("validate", s_path).returncode == 0


# ---- world-frame points -----------------------------------------------------------------------
def test_points_world_against_a_known_transform(tmp_path):
    depth = np.zeros((2, K.height, K.width), np.uint16)
    pix = [(0, 0, 500), (3, 11, 1234), (7, 8, 900), (11, 15, 2000)]   # (v, u, mm)
    for v, u, d in pix:
        depth[1, v, u] = d
    p = depth_session(tmp_path / "d.h5", depth=depth)
    set_extrinsics(p, ext_file(tmp_path / "e.json"), source="test")
    # by hand: pinhole back-projection (row-major, zeros dropped), then R p + t
    cam = np.array([[(u - K.cx) * d / 1000 / K.fx, (v - K.cy) * d / 1000 / K.fy, d / 1000]
                    for v, u, d in pix])
    want = cam @ T_KNOWN[:3, :3].T + T_KNOWN[:3, 3]
    with Session(p) as s:
        got = s.camera.points_world(1)
        assert got.dtype == np.float64 and got.shape == (4, 3)
        assert np.allclose(got, want, atol=1e-6)
        assert s.camera.points_world(0).shape == (0, 3)
        # an explicit transform wins over the stored one
        other = transform(rot(1, 10), [1.0, 2.0, 3.0])
        assert np.allclose(s.camera.points_world(1, other),
                           cam @ other[:3, :3].T + other[:3, 3], atol=1e-6)
        # the camera centre maps to the transform's translation, the table normal is world z
        assert np.allclose(s.extrinsics.to_world(np.zeros((1, 3))), T_KNOWN[:3, 3])

    # a camera-frame point-cloud session: the stored cloud, transformed
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(50, 3)).astype(np.float32)
    q = tmp_path / "p.h5"
    w = SessionWriter(q, glove=False, camera_kind="points", config=WriterConfig(swmr=False))
    w.append_points([cloud], [1], [1], [0])
    w.close()
    set_extrinsics(q, ext_file(tmp_path / "e.json"))
    with Session(q) as s:
        assert np.allclose(s.camera.points_world(0),
                           cloud.astype(np.float64) @ T_KNOWN[:3, :3].T + T_KNOWN[:3, 3])
    # HOT-normalised clouds are not camera metres: refused
    h = tmp_path / "h.h5"
    w = SessionWriter(h, glove=False, camera_kind="points", points_frame="hot_normalised",
                      config=WriterConfig(swmr=False))
    w.append_points([cloud], [1], [1], [0])
    w.close()
    with Session(h) as s, pytest.raises(SessionFormatError, match="hot_normalised"):
        s.camera.points_world(0, T_KNOWN)


def test_older_minor_reads_without_extrinsics(tmp_path):
    p = depth_session(tmp_path / "old.h5")
    with h5py.File(p, "r+") as f:
        f.attrs[F.A_VERSION] = "1.0"
    with Session(p) as s:
        assert s.version == (1, 0) and s.extrinsics is None and s.summary()["extrinsics"] is None
    assert "extrinsics none" in run_capture("info", p).stdout


# ---- refusals (one line, non-zero exit, session unchanged) ----------------------------------------
def test_bad_extrinsics_and_sessions_refused(tmp_path):
    s_path = depth_session(tmp_path / "s.h5")
    before = digest(s_path)
    good = ext_file(tmp_path / "good.json")
    not_rigid = tmp_path / "scaled.json"
    doc = json.loads(good.read_text())
    doc["T_world_camera"][0][0] = 2.0
    not_rigid.write_text(json.dumps(doc))
    foreign = tmp_path / "cal.json"
    default_calibration().save(foreign)                     # a glove calibration, not extrinsics
    future = tmp_path / "v9.json"
    future.write_text(json.dumps({**json.loads(good.read_text()), "version": "9.0"}))
    junk = tmp_path / "junk.json"
    junk.write_text("{not json")
    cases = [(not_rigid, "not a rigid transform"), (foreign, "not an extrinsics file"),
             (future, "not supported"), (junk, "not valid JSON"),
             (tmp_path / "missing.json", "cannot read extrinsics")]
    # through the real CLI: a bad file for --write and for record --extrinsics
    for bad, msg in cases[:2]:
        r = run_capture("calibrate", "extrinsics", "--from-file", bad, "--write", s_path)
        assert_one_line_error(r)
        assert msg in r.stderr
    out = tmp_path / "rec.h5"
    r = run_capture("record", "--glove", "none", "--camera", "synthetic", "--duration", 1,
                    "--out", out, "--extrinsics", not_rigid)
    assert_one_line_error(r)
    assert "not a rigid transform" in r.stderr and not out.exists()
    # the API refuses every bad document before touching the file
    for bad, msg in cases:
        with pytest.raises(ValueError, match=msg):
            set_extrinsics(s_path, bad)
    # missing session, interrupted .partial, session without a camera: CLI refusals
    partial = tmp_path / "live.h5.partial"
    w = SessionWriter(partial, camera_kind="depth", depth_shape=(K.height, K.width),
                      intrinsics=K.to_dict())            # SWMR, never closed: a recording
    w.flush()
    w.abort()
    glove_only = tmp_path / "g.h5"
    wg = SessionWriter(glove_only, config=WriterConfig(swmr=False))
    wg.close()
    keep = {p: digest(p) for p in (partial, glove_only)}
    for target, msg in [(tmp_path / "nope.h5", "no such session file"),
                        (partial, "recording in progress or interrupted"),
                        (glove_only, "no camera stream"),
                        (good, "not an HDF5 session file")]:
        r = run_capture("calibrate", "extrinsics", "--from-file", good, "--write", target)
        assert_one_line_error(r)
        assert msg in r.stderr, r.stderr
    # a computed calibration with a missing session fails before writing its --out file
    r = run_capture("calibrate", "extrinsics", "--points", tmp_path / "x.npy", "--out",
                    tmp_path / "e_out.json", "--write", tmp_path / "nope.h5")
    assert_one_line_error(r)
    assert "no such session file" in r.stderr and not (tmp_path / "e_out.json").exists()
    with pytest.raises(SessionFormatError, match="interrupted"):
        set_extrinsics(partial, good)
    assert digest(s_path) == before
    assert all(digest(p) == d for p, d in keep.items())


def test_set_extrinsics_refuses_a_file_open_elsewhere(tmp_path):
    s_path = depth_session(tmp_path / "s.h5")
    before = digest(s_path)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, h5py; f = h5py.File(sys.argv[1], 'r'); "
                               "print('open', flush=True); sys.stdin.read()", str(s_path)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert holder.stdout.readline().strip() == "open"
        with pytest.raises(SessionFormatError, match="open in another process"):
            set_extrinsics(s_path, ext_file(tmp_path / "e.json"))
    finally:
        holder.stdin.close()
        holder.wait(10)
    assert digest(s_path) == before
    set_extrinsics(s_path, tmp_path / "e.json")              # once closed, it works
    with Session(s_path) as s:
        assert np.array_equal(s.extrinsics.T_world_camera, T_KNOWN)


# ---- drift-corrected forces ---------------------------------------------------------------------
RATE = 40.0


def drifting_session(path, calib, seconds=20.0, seed=1):
    """Glove-only session: every taxel drifts +4 counts/s; index_finger3 pressed 6-10 s."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, seconds, 1 / RATE)
    F_ = np.zeros((len(t), 24, 48))
    cells = LAYOUT.cells[LAYOUT.region_taxels("index_finger3")]
    F_[np.ix_((t > 6) & (t < 10), cells[:, 0], cells[:, 1])] = 20.0
    raw = calib.raw_from_force(F_).astype(float) + 4.0 * t[:, None, None]
    raw = np.clip(np.rint(raw + rng.normal(0, 1.0, raw.shape)), 0, ADC_MAX).astype(np.uint16)
    raw[:, ~LAYOUT.connected] = 0
    tn = 5 * 10**11 + np.rint(t * 1e9).astype(np.int64)
    w = SessionWriter(path, glove_attrs={F.G_CALIB: calib.dumps()}, config=WriterConfig(swmr=False))
    for a in range(0, len(t), 100):
        w.append_glove(raw[a:a + 100], tn[a:a + 100], np.arange(a, min(a + 100, len(t))))
    w.close()
    return raw, (tn - tn[0]) / 1e9


def tared_calibration():
    cal = default_calibration()
    _, b, _, _ = cal.params()
    return GloveCalibration(cal.blocks, voltage_to_raw(b).astype(float), None)


def test_drift_enabled_force_differs_and_matches_the_tracker(tmp_path):
    cal = enable_drift(tared_calibration(), DriftConfig(time_constant_s=2.0))
    p = tmp_path / "drift.h5"
    raw, t_s = drifting_session(p, cal)
    ref = drift_corrected_force(raw, t_s, cal)
    plain = cal.force(raw)
    other = LAYOUT.region_names.index("middle_finger3")
    late = t_s > 17
    with Session(p) as s:
        g = s.glove
        assert g.drift == DriftConfig(time_constant_s=2.0)
        full = g.force()                                   # default: drift on (stored setting)
        assert np.array_equal(full, ref)
        assert np.array_equal(g.force(drift=False), plain)
        m_d = np.stack([LAYOUT.region_means(x) for x in full[late]])[:, other].mean()
        m_p = np.stack([LAYOUT.region_means(x) for x in plain[late]])[:, other].mean()
        assert m_p > 5 * max(m_d, 1e-3)                    # the plain tare reads drift as force
    # random access (fresh reader: checkpoints built on demand, out of order, repeats)
    with Session(p) as s:
        idx = [700, 3, 511, 256, 700, 799, 0, 300]
        assert np.array_equal(s.glove.force(idx), ref[idx])
        assert np.array_equal(s.glove.force(650), ref[650])
        assert np.array_equal(s.glove.force(-1), ref[-1])
        parts = [s.glove.force(slice(a, a + 90)) for a in range(0, len(raw), 90)]
        assert np.array_equal(np.concatenate(parts), ref)
        with pytest.raises(IndexError):
            s.glove.force([len(raw)])


def test_drift_disabled_force_is_unchanged(tmp_path):
    cal = tared_calibration()                              # no drift settings
    p = tmp_path / "plain.h5"
    raw, t_s = drifting_session(p, cal)
    off = tared_calibration()
    off.drift = DriftConfig(enabled=False).to_dict()
    q = tmp_path / "off.h5"
    drifting_session(q, off)
    for path, c in ((p, cal), (q, off)):
        with Session(path) as s:
            assert s.glove.drift is None
            assert np.array_equal(s.glove.force(), c.force(raw))
            assert np.array_equal(s.glove.force(5), c.force(raw[5]))
            # explicitly on: the tracker with default settings (or given ones)
            on = s.glove.force(drift=True)
            assert np.array_equal(on, drift_corrected_force(raw, t_s, c, config=DriftConfig()))
            assert not np.array_equal(on, s.glove.force())
            cfg = DriftConfig(time_constant_s=1.0)
            assert np.array_equal(s.glove.force(slice(0, 50), drift=cfg),
                                  drift_corrected_force(raw[:50], t_s[:50], c, config=cfg))
    # imported (HOT) force: kept exactly, drift refused when asked for
    h = tmp_path / "hot.h5"
    w = SessionWriter(h, glove_force=True, glove_attrs={F.G_CALIB: enable_drift(tared_calibration()).dumps()},
                      config=WriterConfig(swmr=False))
    force = np.random.default_rng(0).uniform(0, 1, (3, 24, 48))
    w.append_glove(np.zeros((3, 24, 48), np.uint16), [1, 2, 3], [0, 1, 2], force=force)
    w.close()
    with Session(h) as s:
        assert np.array_equal(s.glove.force(), force)
        with pytest.raises(ValueError, match="imported"):
            s.glove.force(drift=True)


def test_validate_flags_a_damaged_stored_extrinsics(tmp_path):
    p = depth_session(tmp_path / "s.h5")
    set_extrinsics(p, ext_file(tmp_path / "e.json"))
    assert run_capture("validate", p).returncode == 0
    with h5py.File(p, "r+") as f:
        doc = json.loads(f.attrs[F.A_EXTRINSICS])
        doc["T_world_camera"][2][2] = 5.0
        f.attrs[F.A_EXTRINSICS] = json.dumps(doc)
    r = run_capture("validate", p)
    assert r.returncode == 1 and "not a rigid transform" in r.stdout
    with Session(p) as s, pytest.raises(SessionFormatError, match="extrinsics are unusable"):
        s.camera.points_world(0)
    r = run_capture("info", p)
    assert r.returncode == 0 and "extrinsics ERROR" in r.stdout
