"""The reconstruction pipeline (recon/reconstruct) on real session files: end to end, refine
modes, re-runs, identity, cancel + resume, a session recorded through the recorder, and a
session without glove or extrinsics. The net is a tiny random-init one (tests/helpers): what
is checked is the pipeline, not what the net learned."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from helpers import recon_data as R
from recon.reconstruct import ReconstructConfig, Reconstructor, load_model, reconstruct_session
from sessions.reader import Session
from sessions.reconstruction import open_reconstruction, result_path


@pytest.fixture(scope="module")
def session(tiny_box_sim):
    return R.sessions_of(tiny_box_sim)[0]


@pytest.fixture(scope="module")
def model():
    return R.model()


@pytest.fixture(scope="module")
def tactile(session, model, tmp_path_factory):
    out = tmp_path_factory.mktemp("tactile")
    s = reconstruct_session(session, out, R.fast_config(), model=model)
    return s


def test_end_to_end(tactile, session, model):
    s = tactile
    assert s.status == "done", s.reason
    assert s.frames == s.total == R.FRAMES and s.net_ms > 0 and s.refine_ms >= 0
    with open_reconstruction(s.out) as r, Session(session) as ses:
        assert r.status == "complete" and r.frames == R.FRAMES
        assert r.frame == "world"                       # HOT import: metres in HOT's world frame
        r.check_source(session)
        assert r.model["sha256"] == model.info["sha256"] and r.config["refine"] == "tactile"
        assert ReconstructConfig.from_dict(r.config).chunk == 3
        assert np.array_equal(r.camera_index, np.arange(R.FRAMES))
        assert np.array_equal(r.glove_index, np.arange(R.FRAMES))
        nv = model.tracker.hand.n_vertices
        assert r.hand_faces.shape == tuple(model.tracker.hand.faces.shape)
        c = np.asarray(ses.f["hot"].attrs["norm_centre_m"])
        for i in range(r.frames):
            for refined in (False, True):
                h = r.hand(i, refined)
                assert h.vertices.shape == (nv, 3) and h.joints.shape == (21, 3)
                assert h.pose.shape == (48,) and np.isfinite(h.vertices).all()
            v, f = r.object_mesh(i)
            if len(f):
                assert f.max() < len(v)
                # the object is where the session's cloud is (metres, not normalised units)
                assert np.linalg.norm(v.mean(0) - c) < 0.3
            assert r.contact(i).shape == (model.n_taxels,)
            assert r.taxel_positions(i).shape == (model.n_taxels, 3)
            # forces are the session's, per taxel
            tf = model.tracker.hand.n_taxels
            assert r.forces(i).shape == (tf,)
            from drivers.glove_layout import default_layout
            assert np.allclose(r.forces(i), default_layout().gather(ses.glove.force(i)[None])[0],
                               atol=1e-6)
        d = r.diagnostics_table()
        refined = np.isfinite(d["total"])
        assert refined.any()
        assert (d["iterations"][refined] == 8).all()
        moved = [not np.allclose(r.hand(i).pose, r.hand(i, False).pose)
                 for i in np.flatnonzero(refined)]
        assert any(moved)


def test_refine_off_keeps_the_network_hand(session, model, tactile, tmp_path):
    s = reconstruct_session(session, tmp_path, R.fast_config(refine="off"), model=model)
    assert s.status == "done" and s.frames == 2
    with open_reconstruction(s.out) as r, open_reconstruction(tactile.out) as t:
        for i in range(2):
            assert np.array_equal(r.hand(i).pose, r.hand(i, refined=False).pose)
            # the same network output as in the tactile run (the net does not depend on --refine)
            assert np.allclose(r.hand(i, False).pose, t.hand(i, False).pose, atol=1e-6)
            assert np.allclose(r.object_mesh(i)[0], t.object_mesh(i)[0], atol=1e-6)


def test_rerun_is_a_noop_force_redoes_and_identity_is_checked(session, model, tmp_path):
    cfg = R.fast_config(frames=(0, 1))
    first = reconstruct_session(session, tmp_path, cfg, model=model)
    assert first.status == "done"
    mtime = result_path(session, tmp_path).stat().st_mtime_ns
    again = reconstruct_session(session, tmp_path, cfg, model=model)
    assert again.status == "up-to-date" and again.ok and again.remedy == "redo"
    assert result_path(session, tmp_path).stat().st_mtime_ns == mtime
    # a complete result made with other settings is not passed off as this run's
    other_cfg = reconstruct_session(session, tmp_path, R.fast_config(frames=(0, 1), refine="fixed"),
                                    model=model)
    assert other_cfg.status == "skipped" and not other_cfg.ok and "other settings" in other_cfg.reason
    assert other_cfg.remedy == "redo_or_elsewhere"
    assert result_path(session, tmp_path).stat().st_mtime_ns == mtime
    redo = reconstruct_session(session, tmp_path, cfg, model=model, force=True)
    assert redo.status == "done" and redo.frames == 1
    # a result file of another recording under this session's result name is never attached
    other = R.points_session(tmp_path / "other.h5")
    shutil.copy(result_path(session, tmp_path), result_path(other, tmp_path))
    s = reconstruct_session(other, tmp_path, R.fast_config(), model=model)
    assert s.status == "skipped" and "another recording" in s.reason and s.remedy == "replace"
    with pytest.raises(Exception, match="another recording"):
        with open_reconstruction(result_path(other, tmp_path)) as r:
            r.check_source(other)


def test_cancel_then_resume_equals_an_uninterrupted_run(session, model, tactile, tmp_path):
    s = reconstruct_session(session, tmp_path, R.fast_config(), model=model, cancel=lambda: True)
    assert s.status == "cancelled" and s.frames == 1 and s.remedy == "resume"
    with open_reconstruction(s.out) as r:
        assert r.status == "partial" and r.frames == 1
    no = reconstruct_session(session, tmp_path, R.fast_config(), model=model)
    assert no.status == "skipped" and no.remedy == "resume_or_restart"
    other = reconstruct_session(session, tmp_path, R.fast_config(refine="fixed"), model=model,
                                resume=True)
    assert other.status == "skipped" and "other settings" in other.reason
    assert other.remedy == "restart"
    s2 = reconstruct_session(session, tmp_path, R.fast_config(), model=model, resume=True)
    assert s2.status == "done" and s2.resumed_from == 1 and s2.frames == R.FRAMES
    with open_reconstruction(s2.out) as r, open_reconstruction(tactile.out) as t:
        assert r.frames == t.frames == R.FRAMES
        for i in range(R.FRAMES):
            for refined in (False, True):
                assert np.allclose(r.hand(i, refined).vertices, t.hand(i, refined).vertices, atol=1e-5)
            assert np.allclose(r.object_mesh(i)[0], t.object_mesh(i)[0], atol=1e-5)


def test_a_disk_running_full_stops_cleanly_and_resumes(session, model, tactile, tmp_path,
                                                         monkeypatch):
    """Free space below the reserve before a chunk: the run stops with the chunks written so
    far in a closed, resumable file (HDF5 out of space mid-write would damage it); once there
    is room, --resume completes it. The disk is the hardware here: only its free-space reading
    is replaced."""
    import sessions.writer as W

    real = W.free_bytes
    calls = []

    def free(path):
        calls.append(path)
        return real(path) if len(calls) == 1 else 10 << 20      # full after the first chunk
    monkeypatch.setattr(W, "free_bytes", free)
    cfg = R.fast_config(chunk=1)
    s = reconstruct_session(session, tmp_path, cfg, model=model)
    assert s.status == "failed" and not s.ok and s.frames == 1, s
    assert "disk nearly full (10 MB free" in s.reason and s.remedy == "resume"
    with open_reconstruction(s.out) as r:
        assert r.status == "partial" and r.frames == 1
    monkeypatch.setattr(W, "free_bytes", real)
    s2 = reconstruct_session(session, tmp_path, cfg, model=model, resume=True)
    assert s2.status == "done" and s2.resumed_from == 1 and s2.frames == R.FRAMES
    with open_reconstruction(s2.out) as r, open_reconstruction(tactile.out) as t:
        for i in range(R.FRAMES):
            assert np.allclose(r.hand(i).vertices, t.hand(i).vertices, atol=1e-5)


def test_recorded_session_reconstructs(model, tmp_path, tiny_box_sim):
    """A simulated grasp recorded through the recorder: the virtual glove replays its forces on
    a pty, a replay camera serves its clouds."""
    from drivers.hot import HotSequence
    from drivers.virtual_glove import VirtualGlove
    from recon.hand.hot_adapter import normalisation
    from sessions.record import RecordRequest, record_session

    seq = next(tiny_box_sim.glob("*/*/Sequence*/Depth*"))
    c, sc = normalisation(HotSequence(seq)[0].pointcloud()["pc_ply"])
    g = VirtualGlove(rate_hz=30.0, pattern=f"hot:{seq}")
    g.start()
    try:
        res = record_session(RecordRequest(out=tmp_path / "rec.h5", glove=g.path,
                                           camera=f"replay:{seq}", duration_s=1.5,
                                           replay_rate_hz=10.0, replay_loop=True,
                                           reconnect=False))
    finally:
        g.stop()
    assert res.error is None, res.error
    cfg = R.fast_config(frames=(0, 3), hot_normalisation=(tuple(c), float(sc)), max_skew_ms=100)
    s = reconstruct_session(res.path, tmp_path, cfg, model=model)
    assert s.status == "done", s.reason
    assert s.frames >= 2
    with open_reconstruction(s.out) as r, Session(res.path) as ses:
        assert r.frame == "world" and r.has_forces
        assert (r.glove_index >= 0).all() and (np.abs(r.skew_ms) <= 100).all()
        assert np.array_equal(r.camera_index, ses.pair_indices(100)[0][: r.frames])
    # without the normalisation the session cannot be put in metres: one clear reason
    s = reconstruct_session(res.path, tmp_path / "x", R.fast_config(), model=model)
    assert s.status == "skipped" and "normalised" in s.reason


def test_recorded_forces_reach_the_network_in_hot_units(tmp_path, session):
    """A recording's calibrated forces (N) are divided by FORCE_UNITS_PER_HOT before the network
    and the refinement see them (fed newtons, the votes ran away to kilometres); a HOT import's
    forces are used as imported."""
    from drivers.glove_convert import default_calibration
    from drivers.glove_layout import default_layout
    from drivers.hot import FORCE_UNITS_PER_HOT
    from recon.reconstruct.frames import SessionFrames
    from sessions.writer import SessionWriter, WriterConfig

    lay = default_layout()
    hot = np.zeros((24, 48))
    hot.reshape(-1)[lay.flat_index[:40]] = np.linspace(1e-3, 1.2e-2, 40)   # the real sample's range
    raw = default_calibration().raw_from_force(hot * FORCE_UNITS_PER_HOT)      # what a glove reads
    p = tmp_path / "rec.h5"
    w = SessionWriter(p, glove=True, camera_kind="points", points_frame="camera",
                      config=WriterConfig(swmr=False))
    w.append_points([np.full((300, 3), [0, 0, 0.5], np.float32)], [10 ** 9], [10 ** 9], [0])
    w.append_glove(raw[None], [10 ** 9 + 1000], [0])
    w.close(final={"frames": {"glove": 1, "camera": 1}, "clean": True})
    with Session(p) as s:
        assert not s.glove.has_force
        got = SessionFrames(s, R.fast_config()).forces(0)
    on = hot > 0
    assert np.all(np.abs(got[on] - hot[on]) <= 0.1 * hot[on]) and got.max() < 0.02
    with Session(session) as s:                       # a HOT import: as imported, exactly
        assert s.glove.has_force
        np.testing.assert_array_equal(SessionFrames(s, R.fast_config()).forces(0), s.glove.force(0))


def test_session_without_glove_or_extrinsics(model, tmp_path):
    p = R.points_session(tmp_path / "nog.h5", frames=2, glove=False)
    s = reconstruct_session(p, None, R.fast_config(), model=model)
    assert s.status == "done", s.reason
    assert any("no glove" in w for w in s.warnings) and any("extrinsics" in w for w in s.warnings)
    with open_reconstruction(result_path(p)) as r:
        assert r.frame == "camera" and r.forces(0) is None and not r.has_forces
        assert (r.glove_index == -1).all() and np.isnan(r.skew_ms).all()
        assert r.summary["refine_mode"] == "fixed"


def test_near_live_reconstructor_matches_the_pipeline_network(session, model, tactile):
    """Reconstructor.frame: the same network output frame by frame, refined by streaming."""
    rc = Reconstructor(R.fast_config(), model=model)
    rc.reset()
    from recon.reconstruct.frames import SessionFrames
    with Session(session) as s, open_reconstruction(tactile.out) as t:
        fr = SessionFrames(s, R.fast_config())
        for i in range(2):
            res = rc.frame(fr.points(i), fr.forces(i))
            assert np.allclose(res.net.pose, t.hand(i, False).pose, atol=1e-6)
            assert res.refined.vertices.shape == (model.tracker.hand.n_vertices, 3)
            rec = res.record(i, i, 0.0, 0.0)
            assert rec.camera_index == i and rec.contact.shape == (model.n_taxels,)


def test_missing_or_bad_model(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        load_model(tmp_path / "none.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"\0" * 64)
    with pytest.raises(ValueError):
        load_model(tmp_path / "bad.safetensors")
    from recon.net.tracker import SHIPPED
    if not SHIPPED.is_file():
        with pytest.raises(FileNotFoundError, match="--model"):
            load_model(None)


def test_config_is_checked():
    for bad in (dict(refine="x"), dict(chunk=0), dict(frames=(1, "a")), dict(max_skew_ms=0),
                dict(force_opt={"mode": "off"}), dict(force_opt={"nope": 1}),
                dict(workspace_world=((0, 0, 0), (0, 1, 1))), dict(hot_normalisation=((0, 0), 1))):
        with pytest.raises(ValueError):
            ReconstructConfig(**bad)
    c = ReconstructConfig(frames=(2, None), force_opt={"iterations": 3})
    assert ReconstructConfig.from_dict(c.to_dict()) == c
    # the pipeline's own overrides stay under the user's, and the stored config says them all
    from recon.reconstruct.config import PIPELINE_FORCE_OPT
    assert c.force_opt == {**PIPELINE_FORCE_OPT, "iterations": 3}
    assert c.force_opt_config().w_o == PIPELINE_FORCE_OPT["w_o"]
    assert ReconstructConfig(force_opt={"w_o": 0.5}).force_opt_config().w_o == 0.5
    from recon.force_opt import ForceOptConfig
    assert ReconstructConfig().force_opt_config().iterations == ForceOptConfig().iterations
    import json
    assert ReconstructConfig.from_dict(json.loads(json.dumps(c.to_dict()))).same_run(c)


def test_workspace_crop_mask():
    """``in_box`` (the per-frame crop) gives the plain numpy mask, NaN and inf included, with
    finite and with infinite bounds."""
    from recon.reconstruct.frames import in_box
    rng = np.random.default_rng(0)
    p = rng.uniform(-1, 1, (5000, 3))
    p[rng.integers(0, 5000, 50), rng.integers(0, 3, 50)] = np.nan
    p[rng.integers(0, 5000, 50), rng.integers(0, 3, 50)] = np.inf
    p[rng.integers(0, 5000, 50), rng.integers(0, 3, 50)] = -np.inf
    p[:10] = [0.5, 0.5, 0.5]                            # on the boundary: kept
    for lo, hi in (((-0.5, -0.4, -0.3), (0.5, 0.6, 0.5)),
                   ((-np.inf, -0.4, -0.3), (0.5, np.inf, 0.5))):
        ref = np.all((p >= lo) & (p <= hi), axis=1) & np.isfinite(p).all(1)
        got = in_box(p, lo, hi)
        assert np.array_equal(got, ref) and 100 < got.sum() < 5000 and got[:10].all()


def test_the_cloud_fit_is_the_refinements_first_step(session, model):
    """Fed a cloud of the network hand's own skin shifted by 1 cm, the first step moves the
    hand by about that much (a frame without an object mesh: the refined hand is the fitted
    one); disabled, or with --refine off, the hand stays the network's."""
    from recon.reconstruct.pipeline import refine_chunk
    tr = model.tracker
    tr.reset()
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.1, 0.1, (2000, 3)) + [0, 0, 0.5]
    from dataclasses import replace
    # no object mesh: no point is the object's, and the force-aware step leaves the frame alone
    pred = replace(tr.step(pts, None), mesh_vertices=np.zeros((0, 3)), mesh_faces=np.zeros((0, 3), int))
    _, v = model.hand.posed(pred.pose[None], pred.trans[None])
    shift = np.array([0.01, 0.0, 0.0])
    cloud = [v[0] + shift]
    base = {}
    on = refine_chunk(model, [pred], [None], "fixed", R.fast_config(**base), clouds=cloud)[0]
    moved = on.refined.trans - np.asarray(pred.trans, np.float64)
    assert 0.006 < moved[0] < 0.014 and abs(moved[1]) < 0.004 and abs(moved[2]) < 0.004, moved
    assert on.refine_ms > 0
    off = refine_chunk(model, [pred], [None], "fixed",
                       R.fast_config(cloud_fit={"enabled": False}, **base), clouds=cloud)[0]
    assert np.allclose(off.refined.trans, pred.trans, atol=1e-9)
    none = refine_chunk(model, [pred], [None], "fixed", R.fast_config(refine="off", **base),
                        clouds=cloud)[0]
    assert np.allclose(none.refined.pose, pred.pose, atol=1e-9)


def test_the_up_axis_is_searched_only_where_the_frame_does_not_say(session, model, tactile,
                                                                    tmp_path):
    """A HOT import of simulator output keeps its extrinsics (+z up: nothing searched); a
    session in the camera frame is searched; a resumed searched run chooses on the first frame
    again and equals the uninterrupted one."""
    from recon.net import orientation as O
    from recon.net.orientation import UP_CANDIDATES
    from recon.reconstruct.frames import SessionFrames
    with Session(session) as s:
        assert SessionFrames(s, R.fast_config()).plan.up_known
    assert tactile.up_axis == "+z"
    # frames 1 and 2 are frame 0 turned, so that the search on frame 1 would choose another
    # axis than on frame 0: a resume must choose on frame 0 again
    rng = np.random.default_rng(5)
    a = np.vstack([rng.normal(0, 0.02, (300, 3)) * [1.0, 0.5, 2.0],
                   rng.normal(0, 0.01, (200, 3)) + [0.05, 0.0, 0.03]]) + [0, 0, 0.5]
    tr = model.tracker
    tr.orientation = "search"
    tr.reset()
    first = tr.orient(a)
    for b in (O.to_net(a, Q, a.mean(0)) for Q in UP_CANDIDATES.values()):
        tr.reset()
        if tr.orient(b) != first:
            break
    else:
        pytest.fail("every turn of the cloud was read with the same up axis")
    p = R.points_session(tmp_path / "cam.h5", frames=3, glove=True, clouds=[a, b, b])
    with Session(p) as s:
        assert not SessionFrames(s, R.fast_config()).plan.up_known
    full = reconstruct_session(p, tmp_path / "full", R.fast_config(chunk=1), model=model)
    assert full.status == "done" and full.up_axis == first
    with open_reconstruction(full.out) as r:
        assert r.summary["up_axis"] == full.up_axis
    fixed = reconstruct_session(p, tmp_path / "fixed", R.fast_config(orientation="fixed"),
                                model=model)
    assert fixed.up_axis == "+z"
    n = {"k": 0}

    def cancel():
        n["k"] += 1
        return n["k"] >= 2
    part = reconstruct_session(p, tmp_path / "part", R.fast_config(chunk=1), model=model,
                               cancel=cancel)
    assert part.status == "cancelled" and part.frames == 2
    s2 = reconstruct_session(p, tmp_path / "part", R.fast_config(chunk=1), model=model,
                             resume=True)
    assert s2.status == "done" and s2.resumed_from == 2 and s2.up_axis == full.up_axis
    with open_reconstruction(s2.out) as r, open_reconstruction(full.out) as t:
        for i in range(3):
            for refined in (False, True):
                assert np.allclose(r.hand(i, refined).vertices, t.hand(i, refined).vertices,
                                   atol=1e-5)
            assert np.allclose(r.object_mesh(i)[0], t.object_mesh(i)[0], atol=1e-5)


def test_a_result_made_before_turns_existed_is_the_default_run(session, model, tmp_path):
    """Results written before ``ReconstructConfig.turns`` have no such key in their stored
    config: they are one reading's (the default), so a default re-run is up to date and a run
    with turns is another run, not a resume."""
    import json

    import h5py
    cfg = R.fast_config(frames=(0, 1))
    assert reconstruct_session(session, tmp_path, cfg, model=model).status == "done"
    rp = result_path(session, tmp_path)
    with h5py.File(rp, "r+") as f:
        stored = json.loads(f.attrs["config"])
        assert stored.pop("turns") == 1
        f.attrs["config"] = json.dumps(stored, sort_keys=True)
    with open_reconstruction(rp) as r:
        assert "turns" not in r.config
    mtime = rp.stat().st_mtime_ns
    again = reconstruct_session(session, tmp_path, cfg, model=model)
    assert again.status == "up-to-date", again.reason
    turned = reconstruct_session(session, tmp_path, R.fast_config(frames=(0, 1), turns=2),
                                 model=model)
    assert turned.status == "skipped" and "other settings" in turned.reason
    assert rp.stat().st_mtime_ns == mtime
