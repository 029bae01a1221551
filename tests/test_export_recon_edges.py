"""capture export on a reconstruction, the edges: partial and glove-less results, empty object
meshes, outputs that exist or cannot be written, inputs that are not results. Every refusal is
one line with exit code 1, and the input files are never changed."""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from capture.cli import main
from helpers import recon_data as R
from sessions.reconstruction import FrameRecord, ReconstructionWriter, open_reconstruction


def _md5(p) -> str:
    return hashlib.md5(open(p, "rb").read()).hexdigest()


def _err(capsys) -> str:
    """The command's stderr, checked to be one error line (no traceback)."""
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "Errno" not in err and ".tmp" not in err, err
    return err


@pytest.fixture(scope="module")
def sessions(tiny_box_sim):
    return R.sessions_of(tiny_box_sim)


@pytest.fixture(scope="module")
def results(sessions, tmp_path_factory):
    """A complete result of each simulated session."""
    from recon.reconstruct import reconstruct_session
    out = []
    for s in sessions:
        summ = reconstruct_session(s, tmp_path_factory.mktemp("res"), R.fast_config(), model=R.model())
        assert summ.status == "done", summ.reason
        out.append(summ.out)
    return out


def _copy_with_empty_objects(src, dst, empty: set[int]):
    """A real result file: ``src``'s frames rewritten with the object meshes of ``empty``
    left empty (as the network predicts when its SDF has no zero crossing)."""
    with open_reconstruction(src) as r:
        a = r.f.attrs
        w = ReconstructionWriter.create(
            dst, config=r.config, model=r.model, source=r.source, frame=r.frame,
            hand_faces=r.hand_faces, n_hand_vertices=int(a["n_hand_vertices"]),
            n_taxels=int(a["n_taxels"]), has_forces=r.has_forces, planned_frames=r.frames)
        recs = []
        for i in range(r.frames):
            v, f = r.object_mesh(i)
            if i in empty:
                v, f = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
            d = r.diagnostics(i)
            recs.append(FrameRecord(
                net=r.hand(i, False), refined=r.hand(i), object_vertices=v, object_faces=f,
                contact=r.contact(i), taxels_net=r.taxel_positions(i, False),
                taxels_refined=r.taxel_positions(i), forces=r.forces(i), energies=d["energies"],
                pairs=d["pairs"], iterations=d["iterations"], net_ms=d["net_ms"],
                refine_ms=d["refine_ms"], camera_index=int(r.camera_index[i]),
                glove_index=int(r.glove_index[i]), skew_ms=float(r.skew_ms[i]),
                timestamp_s=float(r.timestamps[i])))
        w.append(recs)
        w.finish(dict(r.summary))
    return dst


def test_meshes_refuse_an_earlier_export_and_say_which_objects_are_empty(results, tmp_path, capsys):
    import trimesh

    res = _copy_with_empty_objects(results[0], tmp_path / "e.recon.h5", {0})
    before = _md5(res)
    out = tmp_path / "m"
    assert main(["export", str(res), "--meshes", str(out)]) == 0
    said = capsys.readouterr().out
    assert "1 of 2 frames have an empty object mesh" in said, said
    assert sorted(p.name for p in out.iterdir()) == ["hand_000000.ply", "hand_000001.ply",
                                                     "object_000001.ply"]
    with open_reconstruction(res) as r:
        t = trimesh.load(out / "object_000001.ply", process=False)
        assert len(t.vertices) == len(r.object_mesh(1)[0])
    # a second export into the same folder would mix two exports: refused
    assert main(["export", str(res), "--meshes", str(out), "--net"]) == 1
    assert "already holds exported meshes" in _err(capsys)
    (tmp_path / "f").write_text("x")
    assert main(["export", str(res), "--meshes", str(tmp_path / "f")]) == 1
    assert "is not a folder" in _err(capsys)
    assert main(["export", str(res), "--meshes", str(tmp_path / "f" / "sub")]) == 1
    assert "cannot create" in _err(capsys)
    assert _md5(res) == before


def test_an_interrupted_export_leaves_nothing_that_blocks_a_retry(results, sessions, tmp_path):
    from recon.reconstruct import export as X
    from sessions.reader import Session

    def stop(_n: int) -> None:
        raise KeyboardInterrupt

    with open_reconstruction(results[0]) as r:
        with pytest.raises(KeyboardInterrupt):
            X.export_meshes(r, tmp_path / "m", progress=stop)
        assert not list((tmp_path / "m").iterdir())
        assert len(X.export_meshes(r, tmp_path / "m")) == 2 * r.frames
        with Session(sessions[0]) as s:
            with pytest.raises(KeyboardInterrupt):
                X.export_hot(r, s, tmp_path / "hot", progress=stop)
            assert not list((tmp_path / "hot").glob("*/*/Sequence*/Depth*"))
            seq = X.export_hot(r, s, tmp_path / "hot")
    assert len(list(seq.glob("Frame*"))) == R.FRAMES


def test_hot_exports_into_one_root_keep_each_others_split_lists(results, tiny_box_sim, tmp_path):
    from drivers.hot import find_sequences, read_split

    root = tmp_path / "hot"
    names = []
    for res in results:
        assert main(["export", str(res), "--hot", str(root)]) == 0
    for seq in find_sequences(root):
        names.append(f"{seq.parents[1].name}-{seq.parent.name}-{seq.name}")
    assert len(names) == 2

    def lists(class_dir):
        return {k: read_split(class_dir / f"{k}.lst") for k in ("train", "val", "test")}

    for seq in find_sequences(root):
        name = f"{seq.parents[1].name}-{seq.parent.name}-{seq.name}"
        src = next(p for p in find_sequences(tiny_box_sim) if p.parts[-4:] == seq.parts[-4:])
        want = {k for k, v in lists(src.parents[2]).items() if name in v}
        assert {k for k, v in lists(seq.parents[2]).items() if name in v} == want, name


def test_file_targets_are_checked_with_one_line(results, tmp_path, capsys):
    res = str(results[0])
    before = _md5(res)
    assert main(["export", res, "--gltf", str(tmp_path / "x.gltf")]) == 1   # a .glb is binary
    assert ".glb" in _err(capsys)
    (tmp_path / "d.glb").mkdir()
    assert main(["export", res, "--gltf", str(tmp_path / "d.glb")]) == 1
    assert "is a folder" in _err(capsys)
    (tmp_path / "d.json").mkdir()
    assert main(["export", res, "--params", str(tmp_path / "d.json")]) == 1
    assert "is a folder" in _err(capsys)
    (tmp_path / "f").write_text("x")
    assert main(["export", res, "--gltf", str(tmp_path / "f" / "x.glb")]) == 1
    assert _err(capsys).startswith(f"capture export: error: cannot write {tmp_path / 'f' / 'x.glb'}")
    assert main(["export", res, "--params", str(tmp_path / "P.NPZ")]) == 0
    assert np.load(tmp_path / "P.NPZ")["refined_pose"].shape == (R.FRAMES, 48)
    assert _md5(res) == before


def test_params_state_what_the_result_is(tmp_path, capsys):
    """A glove-less session refines 'fixed' whatever was asked, and the parameters say so; a
    cancelled run's parameters say they are partial, and the command says how many frames."""
    from recon.reconstruct import reconstruct_session

    s = R.points_session(tmp_path / "ng.h5", frames=3, glove=False)
    summ = reconstruct_session(s, tmp_path, R.fast_config(refine="tactile"), model=R.model())
    assert summ.status == "done", summ.reason
    assert main(["export", str(summ.out), "--params", str(tmp_path / "p.json")]) == 0
    j = json.loads((tmp_path / "p.json").read_text())
    assert j["refine"] == "fixed" and j["refine_requested"] == "tactile"
    assert j["status"] == "complete" and j["frames"] == j["planned_frames"] == 3
    assert j["frame"] == "camera" and j["turns"] == 1 and j["result"] == str(Path(summ.out).resolve())

    s2 = R.points_session(tmp_path / "g.h5", frames=4, glove=True, seed=1)
    calls = {"n": 0}

    def cancel() -> bool:
        calls["n"] += 1
        return calls["n"] > 1
    summ = reconstruct_session(s2, tmp_path, R.fast_config(chunk=1), model=R.model(), cancel=cancel)
    assert summ.status == "cancelled", summ.reason
    capsys.readouterr()
    assert main(["export", str(summ.out), "--params", str(tmp_path / "q.npz")]) == 0
    said = capsys.readouterr().out
    meta = json.loads(str(np.load(tmp_path / "q.npz")["meta"]))
    assert meta["status"] == "partial" and meta["planned_frames"] == 4
    assert f"{meta['frames']} of 4 planned frames" in said, said
    assert meta["refine"] == "tactile"


def test_inputs_that_are_not_results_say_why(results, sessions, tmp_path, capsys):
    res = results[0]
    trunc = tmp_path / "cut.h5"                 # a truncated result not named as one
    trunc.write_bytes(open(res, "rb").read()[:100_000])
    assert main(["export", str(trunc), "--gltf", str(tmp_path / "a.glb")]) == 1
    assert "damaged or truncated" in _err(capsys)
    assert main(["export", str(tmp_path / "gone.h5"), "--meshes", str(tmp_path / "m")]) == 1
    assert "no such file" in _err(capsys)
    sess = tmp_path / "s.h5"
    shutil.copy(sessions[0], sess)
    before = _md5(sess)
    assert main(["export", str(sess), "--params", str(tmp_path / "p.json")]) == 1
    assert "is not a reconstruction" in _err(capsys)
    assert main(["export", str(res), "--params", str(sess)]) == 1    # never over a recording
    assert "refusing to write over it" in _err(capsys)
    assert _md5(sess) == before and not (tmp_path / "p.json").exists()
