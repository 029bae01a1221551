"""Playback of imported HOT ground truth shows the object mesh and the built-in hand's skin."""
from __future__ import annotations

import numpy as np

from drivers.hot import write_frame
from recon.hand import builtin_faces
from sessions import Session
from sessions.hot_io import ground_truth, import_hot


def _sequence(tmp_path, frames=3):
    seq = tmp_path / "000" / "cube00" / "Sequence001" / "Depth001"
    n_hand = int(builtin_faces().max()) + 1
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32) * 0.2
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
    for i in range(frames):
        write_frame(seq / f"Frame{i + 1:03d}",
                    {"points": np.random.default_rng(i).normal(size=(50, 3)),
                     "force": np.zeros((24, 48)), "pc_ply": np.zeros((10, 3), np.float32)},
                    {"points_obj": verts * (1 + 0.1 * i), "faces": faces,
                     "pc_hand": np.full((n_hand, 3), float(i))})
    return seq


def test_session_meshes_from_imported_hot(tmp_path, qapp):
    from capture.gui.session_browser import session_meshes

    out = import_hot(_sequence(tmp_path), tmp_path / "s.h5")
    with Session(out) as s:
        gt = ground_truth(s, 2)
        np.testing.assert_allclose(gt["points_obj"][1], [0.24, 0, 0], rtol=1e-6)
        meshes = session_meshes(s)
        assert meshes is not None
        m = meshes(2)
        v, f = m["object"]
        assert v.shape == (4, 3) and f.shape == (4, 3)
        np.testing.assert_allclose(v[1], [0.24, 0, 0], rtol=1e-6)
        hv, hf = m["hand"]
        assert hf.shape == builtin_faces().shape and (hv == 2.0).all()


class _NoRawFile:
    """A Session whose HDF5 handle is out of reach: the browser must use the sessions API."""

    def __init__(self, s: Session) -> None:
        self._s = s

    def __getattr__(self, name):
        if name == "f":
            raise AssertionError("the session browser read the HDF5 layout directly")
        return getattr(self._s, name)


def test_meshes_go_through_the_sessions_api(tmp_path, qapp):
    from capture.gui import session_browser as sb

    out = import_hot(_sequence(tmp_path), tmp_path / "s.h5")
    with Session(out) as s:
        assert s.has_ground_truth
        m = s.ground_truth_meshes(1)
        v, f = m["object"]
        np.testing.assert_allclose(v[1], [0.22, 0, 0], rtol=1e-6)
        assert f.shape == (4, 3) and m["hand"][1] is None         # HOT stores no hand faces
        assert (m["hand"][0] == 1.0).all()
        assert set(s.ground_truth(1, ["faces"])) == {"faces"}
        shown = sb.session_meshes(_NoRawFile(s))(1)
        assert set(shown) == {"object", "hand"}
        assert shown["object"][0].dtype == np.float32 and shown["object"][1].dtype == np.int32
        np.testing.assert_array_equal(shown["object"][1], f)


def test_no_meshes_without_ground_truth_and_foreign_hands_are_not_drawn(tmp_path, qapp):
    from capture.gui.session_browser import session_meshes
    from sessions.writer import SessionWriter

    w = SessionWriter(tmp_path / "live.h5", camera_kind="points")
    w.append_glove(np.zeros((1, 24, 48), np.uint16), [0], [0])
    w.append_points([np.zeros((5, 3), np.float32)], [0], [0], [0])
    w.close()
    with Session(tmp_path / "live.h5") as s:
        assert not s.has_ground_truth and s.ground_truth(0) == {}
        assert s.ground_truth_meshes(0) == {}
        assert session_meshes(s) is None
    # a hand with another model's vertex count (e.g. MANO's 778): object only
    seq = tmp_path / "h" / "000" / "cube00" / "Sequence001" / "Depth001"
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
    write_frame(seq / "Frame001", {"points": np.zeros((5, 3)), "force": np.zeros((24, 48))},
                {"points_obj": np.eye(4, 3, dtype=np.float32), "faces": faces,
                 "pc_hand": np.zeros((778, 3))})
    with Session(import_hot(seq, tmp_path / "mano.h5")) as s:
        assert set(s.ground_truth_meshes(0)) == {"object", "hand"}
        assert set(session_meshes(s)(0)) == {"object"}


def test_mesh_sources_combine_first_wins(tmp_path, qapp, monkeypatch):
    """The extension point for reconstruction results: a source in front of the ground truth
    supplies the meshes it has; the ground truth fills in the rest."""
    from capture.gui import session_browser as sb

    recon_hand = (np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.int32))
    monkeypatch.setattr(sb, "MESH_SOURCES",
                        (lambda s: (lambda ci: {"hand": recon_hand}),) + sb.MESH_SOURCES)
    out = import_hot(_sequence(tmp_path), tmp_path / "s.h5")
    with Session(out) as s:
        m = sb.session_meshes(s)(0)
    assert m["hand"] is recon_hand and m["object"][0].shape == (4, 3)


def test_playback_frames_carry_the_meshes_of_their_camera_frame(tmp_path, qapp, monkeypatch):
    """PlaybackSource hands each snapshot the meshes of the camera frame it shows: the imported
    ground truth, and what a source registered in MESH_SOURCES adds (the place reconstruction
    results plug in); a session without meshes has none."""
    from capture.gui import session_browser as sb

    out = import_hot(_sequence(tmp_path, frames=4), tmp_path / "s.h5")
    per_frame = np.random.default_rng(0).normal(size=(4, 30, 3)).astype(np.float32)
    tri = np.array([[0, 1, 2], [2, 3, 4]], np.int32)

    def results(session):      # a stand-in for stored reconstruction results
        return lambda ci: {"hand": (per_frame[ci], tri)}

    monkeypatch.setattr(sb, "MESH_SOURCES", (results,) + sb.MESH_SOURCES)
    src = sb.PlaybackSource(Session(out))
    try:
        src.seek(2 / 30.0)                  # imported frame i is at i / fps (30)
        vf = src.snapshot()
        assert vf.extra["camera_index"] == 2
        np.testing.assert_array_equal(vf.meshes["hand"][0], per_frame[2])
        np.testing.assert_allclose(vf.meshes["object"][0][1], [0.24, 0, 0], rtol=1e-6)
    finally:
        src.close()
    monkeypatch.undo()
    from sessions.writer import SessionWriter

    plain = tmp_path / "plain.h5"
    w = SessionWriter(plain, camera_kind="points")
    w.append_glove(np.zeros((2, 24, 48), np.uint16), [0, 10**8], [0, 1])
    w.append_points([np.zeros((5, 3), np.float32)] * 2, [0, 10**8], [0, 10**8], [0, 1])
    w.close()
    src = sb.PlaybackSource(Session(plain))
    try:
        assert src.snapshot().meshes is None
    finally:
        src.close()
