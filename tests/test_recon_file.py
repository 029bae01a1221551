"""The reconstruction result file (sessions/reconstruction.py): writer, lazy reader, SWMR
reading while it grows, resumption, identity and refusal of foreign files."""
from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest

from drivers.errors import SessionFormatError
from helpers.recon_data import points_session
from sessions.reconstruction import (FrameRecord, HandFrame, ReconstructionWriter,
                                     identity_mismatch, open_reconstruction, result_path,
                                     source_identity)

T, V = 5, 7


def _rec(i: int, rng, n_obj: int) -> FrameRecord:
    def hand():
        return HandFrame(rng.normal(size=48), rng.normal(size=3), np.zeros(10),
                         rng.normal(size=(21, 3)), rng.normal(size=(V, 3)).astype(np.float32))
    return FrameRecord(camera_index=10 + i, glove_index=20 + i, skew_ms=0.5 * i, timestamp_s=i / 30,
                       net=hand(), refined=hand(),
                       object_vertices=rng.normal(size=(n_obj, 3)).astype(np.float32),
                       object_faces=rng.integers(0, max(n_obj, 1), (max(n_obj - 2, 0), 3)).astype(np.int32),
                       contact=rng.random(T) > 0.5, taxels_net=rng.normal(size=(T, 3)),
                       taxels_refined=rng.normal(size=(T, 3)), forces=rng.random(T),
                       energies={"E": 1.0 * i, "B": 2.0, "L_r": 3.0, "L_o": 4.0, "total": 5.0},
                       pairs=3 + i, iterations=8, net_ms=12.5, refine_ms=4.25)


def _create(path, **kw):
    args = dict(config={"refine": "tactile"}, model={"sha256": "ab"}, source={"streams_hash": "h",
                "created_utc": "c"}, frame="world", hand_faces=np.array([[0, 1, 2]]),
                n_hand_vertices=V, n_taxels=T, has_forces=True, planned_frames=5)
    args.update(kw)
    return ReconstructionWriter.create(path, **args)


def test_roundtrip_swmr_refresh_and_resume(tmp_path):
    rng = np.random.default_rng(0)
    recs = [_rec(i, rng, n) for i, n in enumerate([6, 0, 9, 4, 5])]   # frame 1: empty mesh
    p = tmp_path / "S.recon.h5"
    w = _create(p)
    w.append(recs[:2])
    with open_reconstruction(p) as r:          # readable while being written (SWMR)
        assert r.frames == 2 and r.status == "partial"
        w.append(recs[2:3])
        r.refresh()
        assert r.frames == 3
        assert np.array_equal(r.hand(2, refined=False).pose, recs[2].net.pose)
    w.close()                                   # interrupted: resumable
    w = ReconstructionWriter.resume(p)
    assert w.frames == 3
    w.append(recs[3:])
    w.finish({"note": "x"})
    with open_reconstruction(p) as r:
        assert (r.frames, r.status, r.frame, r.planned_frames) == (5, "complete", "world", 5)
        assert r.summary["note"] == "x" and r.summary["frames"] == 5
        assert r.config == {"refine": "tactile"} and r.model == {"sha256": "ab"}
        assert np.array_equal(r.camera_index, [10, 11, 12, 13, 14])
        assert np.array_equal(r.glove_index, [20, 21, 22, 23, 24])
        assert np.allclose(r.skew_ms, [0, 0.5, 1, 1.5, 2]) and np.allclose(r.timestamps[1], 1 / 30)
        for i, rec in enumerate(recs):
            h = r.hand(i)
            assert np.array_equal(h.pose, rec.refined.pose) and np.array_equal(h.trans, rec.refined.trans)
            assert np.array_equal(h.joints, rec.refined.joints) and h.shape.shape == (10,)
            assert np.array_equal(h.vertices, rec.refined.vertices)
            v, f = r.object_mesh(i)
            assert np.array_equal(v, rec.object_vertices) and np.array_equal(f, rec.object_faces)
            assert v.dtype == np.float32 and f.dtype == np.int32
            assert np.array_equal(r.contact(i), rec.contact)
            assert np.allclose(r.taxel_positions(i, refined=False), rec.taxels_net)
            assert np.allclose(r.forces(i), rec.forces)
            d = r.diagnostics(i)
            assert d["energies"]["E"] == i and d["pairs"] == 3 + i and d["iterations"] == 8
            assert d["net_ms"] == 12.5 and d["refine_ms"] == 4.25 and d["write_ms"] >= 0
        assert r.object_mesh(1)[0].shape == (0, 3)
        tab = r.diagnostics_table()
        assert set(tab) >= {"E", "B", "L_r", "L_o", "total", "pairs", "iterations", "net_ms",
                            "refine_ms", "write_ms", "skew_ms"}
        assert all(len(a) == 5 for a in tab.values())
        assert r.hand_faces.tolist() == [[0, 1, 2]]
        with pytest.raises(IndexError):
            r.hand(5)
    with pytest.raises(ValueError, match="complete"):
        ReconstructionWriter.resume(p)
    with pytest.raises(FileExistsError):
        _create(p)


def test_torn_batch_is_not_counted(tmp_path):
    """A batch cut before its commit marker (as by a crash) does not count."""
    rng = np.random.default_rng(1)
    p = tmp_path / "S.recon.h5"
    w = _create(p, has_forces=False)
    w.append([_rec(0, rng, 4)])
    # half a frame: payload datasets grown, the marker not
    for name in ("hand/net/pose", "glove_index", "object/vertices_end"):
        ds = w.f[name]
        ds.resize(ds.shape[0] + 1, axis=0)
    w.f.flush()
    with open_reconstruction(p) as r:
        assert r.frames == 1 and r.forces(0) is None
    w.close()


def test_foreign_files_refused(tmp_path):
    s = points_session(tmp_path / "S.h5", frames=1)
    with pytest.raises(SessionFormatError, match="session file, not a reconstruction"):
        open_reconstruction(s)
    (tmp_path / "x.recon.h5").write_text("hello")
    with pytest.raises(SessionFormatError, match="not an HDF5"):
        open_reconstruction(tmp_path / "x.recon.h5")
    with h5py.File(tmp_path / "y.recon.h5", "w") as f:
        f.attrs["format"] = "vitam-recon"
        f.attrs["format_version"] = "2.0"
    with pytest.raises(SessionFormatError, match="2.0 is not supported"):
        open_reconstruction(tmp_path / "y.recon.h5")
    assert result_path(s) == tmp_path / "S.recon.h5"
    assert result_path("a/b/S.h5", "out") == __import__("pathlib").Path("out/S.recon.h5")


def test_identity_tells_recordings_apart(tmp_path):
    from sessions.reader import Session

    a = points_session(tmp_path / "a.h5")
    b = points_session(tmp_path / "b.h5")                  # same data, another recording
    c = tmp_path / "c.h5"
    shutil.copy(a, c)                                      # a copy is the same recording
    with Session(a) as sa, Session(b) as sb, Session(c) as sc:
        ia, ib, ic = source_identity(sa), source_identity(sb), source_identity(sc)
    assert ia["streams_hash"] == ic["streams_hash"] and identity_mismatch(ia, ic) is None
    assert identity_mismatch(ia, ib) is not None
    assert ia["frames"] == {"glove": 3, "camera": 3} and ia["size"] == a.stat().st_size
    p = tmp_path / "a.recon.h5"
    w = _create(p, source=ia)
    w.finish()
    with open_reconstruction(p) as r:
        r.check_source(a)
        r.check_source(c)
        with pytest.raises(SessionFormatError, match="another recording"):
            r.check_source(b)
