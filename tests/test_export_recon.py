"""capture export on a reconstruction: per-frame meshes, the animated glTF, hand parameters and
HOT-layout predictions, read back by Open3D / trimesh / the HOT reader with the right counts."""
from __future__ import annotations

import json

import numpy as np
import pytest

from capture.cli import main
from helpers import recon_data as R
from sessions.reconstruction import open_reconstruction


@pytest.fixture(scope="module")
def result(tiny_box_sim, tmp_path_factory):
    from recon.reconstruct import reconstruct_session
    s = R.sessions_of(tiny_box_sim)[1]
    summ = reconstruct_session(s, tmp_path_factory.mktemp("res"), R.fast_config(), model=R.model())
    assert summ.status == "done", summ.reason
    return summ.out


def test_meshes_read_back(result, tmp_path, capsys):
    import open3d as o3d
    import trimesh

    assert main(["export", result, "--meshes", str(tmp_path / "m")]) == 0
    with open_reconstruction(result) as r:
        for i in range(r.frames):
            h = r.hand(i)
            m = o3d.io.read_triangle_mesh(str(tmp_path / "m" / f"hand_{i:06d}.ply"))
            assert len(m.vertices) == len(h.vertices) and len(m.triangles) == len(r.hand_faces)
            assert np.allclose(np.asarray(m.vertices), h.vertices, atol=1e-6)
            v, f = r.object_mesh(i)
            p = tmp_path / "m" / f"object_{i:06d}.ply"
            assert p.exists() == bool(len(f))
            if len(f):
                t = trimesh.load(p, process=False)
                assert len(t.vertices) == len(v) and len(t.faces) == len(f)
    assert main(["export", result, "--meshes", str(tmp_path / "o"), "--mesh-format", "obj",
                 "--net"]) == 0
    with open_reconstruction(result) as r:
        t = trimesh.load(tmp_path / "o" / "hand_000000.obj", process=False)
        assert np.allclose(t.vertices, r.hand(0, refined=False).vertices, atol=1e-5)


def test_gltf_scene(result, tmp_path):
    import trimesh

    out = tmp_path / "r.glb"
    assert main(["export", result, "--gltf", str(out)]) == 0
    scene = trimesh.load(out)
    doc_len = int.from_bytes(out.read_bytes()[12:16], "little")
    doc = json.loads(out.read_bytes()[20:20 + doc_len])
    with open_reconstruction(result) as r:
        n_obj = sum(bool(len(r.object_mesh(i)[1])) for i in range(r.frames))
        assert len(scene.geometry) == r.frames + n_obj
        g = scene.geometry["hand_000001"]
        assert g.vertices.shape == r.hand(1).vertices.shape
        assert np.allclose(np.sort(g.vertices[:, 0]), np.sort(r.hand(1).vertices[:, 0]), atol=1e-5)
        assert len(doc["animations"][0]["channels"]) == r.frames
        assert doc["extras"]["units"] == "metres"


def test_params_npz_and_json(result, tmp_path):
    assert main(["export", result, "--params", str(tmp_path / "p.npz")]) == 0
    assert main(["export", result, "--params", str(tmp_path / "p.json")]) == 0
    z = np.load(tmp_path / "p.npz")
    meta = json.loads(str(z["meta"]))
    j = json.loads((tmp_path / "p.json").read_text())
    with open_reconstruction(result) as r:
        assert z["refined_pose"].shape == (r.frames, 48) and z["net_joints"].shape == (r.frames, 21, 3)
        assert np.allclose(z["refined_trans"][0], r.hand(0).trans)
        assert np.allclose(j["refined_pose"], z["refined_pose"])
    for d in (meta, j):
        assert d["units"].startswith("metres") and d["handedness"] == "right"
        assert d["frame"] == "world" and "MANO" in d["convention"] and len(d["joint_names"]) == 21
    assert main(["export", result, "--params", str(tmp_path / "p.txt")]) == 1


def test_hot_layout_predictions(result, tmp_path, tiny_box_sim):
    from drivers.hot import HotSequence
    from recon.force_hand import HotHandForward
    from recon.hand.hot_adapter import normalisation

    assert main(["export", result, "--hot", str(tmp_path / "hot")]) == 0
    seq_dir = next((tmp_path / "hot").glob("*/*/Sequence*/Depth*"))
    seq = HotSequence(seq_dir)
    hf = HotHandForward(R.model().tracker.hand, convention="hot")
    with open_reconstruction(result) as r:
        assert len(seq) == r.frames
        c, s = normalisation(seq[0].pointcloud()["pc_ply"])
        for i in range(r.frames):
            pts = seq[i].points()
            mano = pts["mano"]
            # the HOT rows pose (HOT's R_fix convention) onto the stored hand, in metres
            _, v = hf.posed(mano[1:].reshape(1, 48), mano[0].reshape(1, 3))
            assert np.allclose(v[0], r.hand(i).vertices, atol=1e-4)
            assert np.allclose(pts["pc_hand"] * s + c, r.hand(i).vertices, atol=1e-5)
            ov, of = r.object_mesh(i)
            if len(of):
                assert np.allclose(pts["points_obj"] * s + c, ov, atol=1e-5)
                assert np.array_equal(pts["faces"], of)
    # a session file is refused for reconstruction-only exports, with one line
    assert main(["export", str(R.sessions_of(tiny_box_sim)[1]), "--gltf", str(tmp_path / "x.glb")]) == 1


def test_a_partial_range_exports_under_its_source_frames(tiny_box_sim, tmp_path, capsys):
    """A result of camera frame 1 only writes its HOT frame named as the source's (the predictions
    line up with the source's ground truth), in the source's split, and meshes named by the
    camera frame index; a moved source is named in the error."""
    import shutil

    from drivers.hot import HotSequence, find_sequences
    from recon.reconstruct import reconstruct_session

    def splits(class_dir):
        return {k: (class_dir / f"{k}.lst").read_text().split() for k in ("train", "val", "test")}

    src = R.sessions_of(tiny_box_sim)[0]
    sess = tmp_path / "s.h5"
    shutil.copy(src, sess)
    summ = reconstruct_session(sess, tmp_path, R.fast_config(frames=(1, 2)), model=R.model())
    assert summ.status == "done" and summ.frames == 1, summ.reason
    assert main(["export", str(summ.out), "--hot", str(tmp_path / "hot")]) == 0
    out_seq = next((tmp_path / "hot").glob("*/*/Sequence*/Depth*"))
    rel = out_seq.relative_to(tmp_path / "hot")
    src_seq = next(p for p in find_sequences(tiny_box_sim) if str(p).endswith(str(rel)))
    out_frames, src_frames = HotSequence(out_seq).frames, HotSequence(src_seq).frames[1:2]
    assert [f.path.name for f in out_frames] == [f.path.name for f in src_frames]
    for fo, fs in zip(out_frames, src_frames):
        assert np.allclose(fo.pointcloud()["points"], fs.pointcloud()["points"])
    name = f"{out_seq.parents[1].name}-{out_seq.parent.name}-{out_seq.name}"
    want = {k for k, v in splits(src_seq.parents[2]).items() if name in v}
    assert {k for k, v in splits(out_seq.parents[2]).items() if name in v} == want
    assert main(["export", str(summ.out), "--meshes", str(tmp_path / "m")]) == 0
    assert sorted(p.name for p in (tmp_path / "m").glob("hand_*")) == ["hand_000001.ply"]
    capsys.readouterr()
    sess.rename(tmp_path / "moved.h5")
    assert main(["export", str(summ.out), "--hot", str(tmp_path / "hot2")]) == 1
    err = capsys.readouterr().err
    assert "is not there (moved?); give it with --session PATH" in err, err
    assert main(["export", str(summ.out), "--hot", str(tmp_path / "hot2"),
                 "--session", str(tmp_path / "moved.h5")]) == 0
