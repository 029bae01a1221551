"""Exports of a result file ``S.recon.h5``: per-frame meshes (PLY/OBJ), one animated glTF
scene, hand parameters (.npz / .json) and predictions in the HOT layout.

Units: metres, in the result's frame (``Reconstruction.frame``: world, or camera without
extrinsics). The hand is the refined one unless ``refined=False`` (the network's).
"""
from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Callable

import numpy as np

from drivers.fileio import atomic_write, atomic_write_text
from sessions.reconstruction import Reconstruction

HAND_CONVENTION = (
    "MANO parameterisation: pose = 48 axis-angle values (radians), the global rotation then 15 "
    "finger joints x 3 in MANO order (index 1-3, middle 1-3, little 1-3, ring 1-3, thumb 1-3), "
    "relative to the flat hand (MANO flat_hand_mean=True); joints = 16 joints then 5 tips in "
    "MANO order. Posing: hand_points = model(pose, shape) + trans with the model's wrist at its "
    "origin (no extra fixed rotation; HOT's R_fix is NOT applied: the HOT export folds it in). "
    "shape: 10 values, zeros = the built-in vitam-hand's mean shape (not MANO betas unless the "
    "result's hand_model is 'mano').")


MESH_GLOBS = ("hand_*.ply", "object_*.ply", "hand_*.obj", "object_*.obj")
"""Names of the files ``export_meshes`` writes: a folder already holding any is refused."""


def _frames(r: Reconstruction, frames) -> list[int]:
    return list(range(r.frames)) if frames is None else [int(i) for i in frames]


def _file_target(path, suffixes: tuple[str, ...], what: str) -> Path:
    """``path`` as a Path after checking it can name the output file: its suffix is one of
    ``suffixes`` (any case) and it is not a folder (ValueError, one line)."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise ValueError(f"{p}: {what} writes {' or '.join(suffixes)} files")
    if p.is_dir():
        raise ValueError(f"{p} is a folder; {what} writes one file ({' or '.join(suffixes)})")
    return p


def _mesh_dir(out_dir) -> Path:
    """The mesh output folder, created: not a file, and holding no meshes of an earlier export
    (they would mix with this one's; FileExistsError, one line)."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} exists and is not a folder; --meshes writes into a folder")
    if out.is_dir():
        old = next((q for g in MESH_GLOBS for q in out.glob(g)), None)
        if old is not None:
            raise FileExistsError(f"{out} already holds exported meshes ({old.name}, ...); "
                                  f"choose another folder or empty it")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"cannot create {out}: {e.strerror or e}") from None
    return out


# ---- meshes ------------------------------------------------------------------------------------
def export_meshes(r: Reconstruction, out_dir, fmt: str = "ply", refined: bool = True,
                  frames=None, progress: Callable[[int], None] | None = None) -> list[Path]:
    """``out_dir/hand_NNNNNN.<fmt>`` and ``object_NNNNNN.<fmt>`` per frame, NNNNNN the session's
    camera frame index (trimesh; PLY binary or OBJ; vertices in metres, the result's frame); an
    empty object mesh writes no file. ``out_dir`` must not hold meshes of an earlier export
    (FileExistsError); if the export fails or is interrupted, the files it wrote are removed.
    Returns the files written."""
    import trimesh

    if fmt not in ("ply", "obj"):
        raise ValueError(f"mesh format must be ply or obj, not {fmt!r}")
    out = _mesh_dir(out_dir)
    faces = r.hand_faces
    written: list[Path] = []
    try:
        for i in _frames(r, frames):
            h = r.hand(i, refined)
            parts = [("hand", h.vertices, faces)]
            v, f = r.object_mesh(i)
            if len(f):
                parts.append(("object", v, f))
            for name, v, f in parts:
                m = trimesh.Trimesh(np.asarray(v, np.float64), np.asarray(f, np.int64), process=False)
                p = out / f"{name}_{int(r.camera_index[i]):06d}.{fmt}"
                written.append(p)
                m.export(p)
            if progress:
                progress(1)
    except BaseException:
        for p in written:          # a retry is not refused by a half-written folder
            p.unlink(missing_ok=True)
        raise
    return written


# ---- glTF --------------------------------------------------------------------------------------
def export_gltf(r: Reconstruction, path, refined: bool = True, frames=None, fps: float | None = None,
                progress: Callable[[int], None] | None = None) -> Path:
    """One binary glTF 2.0 scene (.glb) for any viewer: per frame a hand node and an object
    node, shown in turn by a step-interpolated scale animation at the frames' session times
    (``fps``: a fixed rate instead). Metres, the result's frame. ``path`` must end in .glb
    (a .gltf file is JSON text, which this binary container is not)."""
    path = _file_target(path, (".glb",), "--gltf")
    idx = _frames(r, frames)
    if not idx:
        raise ValueError(f"{r.path} has no frames to export")
    t = r.timestamps[idx] if fps is None else np.arange(len(idx)) / float(fps)
    t = np.asarray(t, np.float64) - float(t[0])
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        t = np.arange(len(idx)) / 30.0
    bin_parts: list[bytes] = []
    offset = 0
    views, accessors, meshes, nodes, materials = [], [], [], [], []
    materials.append({"name": "hand", "pbrMetallicRoughness": {"baseColorFactor": [0.9, 0.7, 0.6, 1],
                                                                "metallicFactor": 0}})
    materials.append({"name": "object", "pbrMetallicRoughness": {"baseColorFactor": [0.3, 0.5, 0.9, 1],
                                                                  "metallicFactor": 0}})

    def add(data: np.ndarray, target: int | None, comp: int, kind: str, minmax: bool = False) -> int:
        nonlocal offset
        raw = np.ascontiguousarray(data).tobytes()
        pad = (-len(raw)) % 4
        bin_parts.append(raw + b"\0" * pad)
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        views.append(view)
        offset += len(raw) + pad
        acc = {"bufferView": len(views) - 1, "componentType": comp, "count": int(len(data)),
               "type": kind}
        if minmax:
            acc["min"] = [float(x) for x in np.atleast_1d(data.min(0))]
            acc["max"] = [float(x) for x in np.atleast_1d(data.max(0))]
        accessors.append(acc)
        return len(accessors) - 1

    FLOAT, UINT = 5126, 5125
    hand_faces = r.hand_faces.astype(np.uint32).reshape(-1)
    frame_nodes = []
    for k, i in enumerate(idx):
        kids = []
        h = r.hand(i, refined)
        parts = [("hand", h.vertices, hand_faces, 0)]
        v, f = r.object_mesh(i)
        if len(f):
            parts.append(("object", v, f.astype(np.uint32).reshape(-1), 1))
        for name, v, f, mat in parts:
            pos = add(np.asarray(v, np.float32).reshape(-1, 3), 34962, FLOAT, "VEC3", minmax=True)
            ind = add(np.asarray(f, np.uint32), 34963, UINT, "SCALAR")
            meshes.append({"name": f"{name}_{int(r.camera_index[i]):06d}", "primitives": [
                {"attributes": {"POSITION": pos}, "indices": ind, "material": mat}]})
            nodes.append({"name": f"{name}_{int(r.camera_index[i]):06d}", "mesh": len(meshes) - 1})
            kids.append(len(nodes) - 1)
        nodes.append({"name": f"frame_{int(r.camera_index[i]):06d}", "children": kids,
                      "scale": [1.0, 1.0, 1.0] if k == 0 else [0.0, 0.0, 0.0]})
        frame_nodes.append(len(nodes) - 1)
        if progress:
            progress(1)
    samplers, channels = [], []
    if len(idx) > 1:
        times = add(t.astype(np.float32), None, FLOAT, "SCALAR", minmax=True)
        for k, n in enumerate(frame_nodes):
            s = np.zeros((len(idx), 3), np.float32)
            s[k] = 1.0
            out = add(s, None, FLOAT, "VEC3")
            samplers.append({"input": times, "output": out, "interpolation": "STEP"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": n, "path": "scale"}})
    doc = {"asset": {"version": "2.0", "generator": "vitam-capture reconstruct export"},
           "scene": 0, "scenes": [{"nodes": frame_nodes}], "nodes": nodes, "meshes": meshes,
           "materials": materials, "accessors": accessors, "bufferViews": views,
           "buffers": [{"byteLength": offset}],
           "extras": {"units": "metres", "frame": r.frame, "source": r.source.get("path", "")}}
    if channels:
        doc["animations"] = [{"name": "reconstruction", "samplers": samplers, "channels": channels}]
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * ((-len(js)) % 4)
    binary = b"".join(bin_parts)
    total = 12 + 8 + len(js) + 8 + len(binary)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(fh) -> None:
        fh.write(struct.pack("<III", 0x46546C67, 2, total))
        fh.write(struct.pack("<II", len(js), 0x4E4F534A))
        fh.write(js)
        fh.write(struct.pack("<II", len(binary), 0x004E4942))
        fh.write(binary)

    atomic_write(path, write)      # never a truncated .glb (disk full), never over a recording
    return path


# ---- parameters --------------------------------------------------------------------------------
def hand_params_doc(r: Reconstruction) -> dict:
    """Every frame's hand parameters (net and refined) with units, frame, handedness and the
    MANO convention stated, and what the result is: ``status`` (complete, or partial: only
    ``frames`` of ``planned_frames`` written), the refinement that ran (``refine``: a session
    without a glove runs 'fixed' whatever was asked, ``refine_requested``) and the turns."""
    from recon.hand import KEYPOINT_NAMES

    net, ref = r.hand_params(False), r.hand_params(True)
    from .config import refine_ran

    asked = r.config.get("refine")
    ran = refine_ran(r)
    meta = {"format": "vitam-hand-params", "version": "1.0", "units": "metres (lengths), radians (angles)",
            "frame": r.frame, "frame_note": ("world: table frame, z up, from the session's camera "
                                             "extrinsics (HOT imports: HOT's world frame)"
                                             if r.frame == "world" else
                                             "camera: x right, y down, z forward (no extrinsics stored)"),
            "handedness": "right", "hand_model": str(r.f.attrs.get("hand_model", "")),
            "convention": HAND_CONVENTION, "joint_names": list(KEYPOINT_NAMES),
            "source_session": r.source.get("path", ""), "result": str(Path(r.path).resolve()),
            "model_sha256": r.model.get("sha256"), "refine": ran, "refine_requested": asked,
            "turns": int(r.config.get("turns") or 1), "status": r.status,
            "frames": int(r.frames), "planned_frames": int(r.planned_frames)}
    arrays = {"camera_index": r.camera_index, "glove_index": r.glove_index,
              "timestamp_s": r.timestamps}
    for name, d in (("net", net), ("refined", ref)):
        for k, v in d.items():
            arrays[f"{name}_{k}"] = v
    return {"meta": meta, "arrays": arrays}


def export_params(r: Reconstruction, path) -> Path:
    """``.npz`` (arrays + a ``meta`` JSON string) or ``.json`` (everything as lists); lengths in
    metres, angles in radians (``hand_params_doc``)."""
    path = _file_target(path, (".npz", ".json"), "--params")
    doc = hand_params_doc(r)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".npz":
        atomic_write(path, lambda f: np.savez(f, meta=np.array(json.dumps(doc["meta"])),
                                              **doc["arrays"]))
    else:
        out = dict(doc["meta"])
        out.update({k: np.asarray(v).tolist() for k, v in doc["arrays"].items()})
        atomic_write_text(path, json.dumps(out))
    return path


# ---- HOT layout ----------------------------------------------------------------------------
def export_hot(r: Reconstruction, session, root, refined: bool = True,
               progress: Callable[[int], None] | None = None) -> Path:
    """Predictions in the HOT layout (docs/hot-format.md) under ``root``: per frame
    ``pointcloud.npz`` (the session's cloud and force, ``pc_ply``) and ``points.npz`` with the
    predicted ``mano`` rows (HOT convention, R_fix folded in), ``points_obj`` + ``faces`` (the
    predicted object) and ``pc_hand`` (the hand's vertices), positions in n.u. The normalisation
    is the session's (HOT imports) or, for live recordings, the first frame's predicted object
    (its vertices are written as ``pc_ply``, so readers recover it). ``session``: the open
    source ``sessions.reader.Session`` (checked to be this result's). The sequence is added to
    its split list beside those already under ``root`` (as the session export does); the
    sequence folder must be empty, and is removed again if the export fails or is interrupted."""
    from drivers.hot import write_frame
    from recon.hand.hot_adapter import normalisation, world_params_to_hot
    from sessions.hot_io import add_to_split, cleaned_on_failure

    from .frames import SessionFrames
    from .config import ReconstructConfig

    if r.frames == 0:
        raise ValueError(f"{r.path} has no frames to export")
    r.check_source(session.path)
    cfg = ReconstructConfig.from_dict(r.config)
    fr = SessionFrames(session, cfg)
    meta = session.metadata.get("hot") or {}
    if "hot" in session.f and "norm_scale_m" in session.f["hot"].attrs:
        c = np.asarray(session.f["hot"].attrs["norm_centre_m"], np.float64)
        s = float(session.f["hot"].attrs["norm_scale_m"])
        ply = session.ground_truth(0, ("pc_ply",)).get("pc_ply")
    else:
        ply = None
        c = s = None
    if ply is None:
        for i in range(r.frames):
            v, _ = r.object_mesh(i)
            if len(v):
                ply = np.asarray(v, np.float32)
                break
        if ply is None:
            raise ValueError(f"{r.path}: no frame has an object mesh to define HOT's normalisation")
        if c is None:
            c, s = normalisation(ply)
    cls = str(meta.get("class_id") or "live")
    obj = str(meta.get("object") or Path(session.path).stem).replace("-", "_").replace("/", "_")
    seq_dir = Path(root) / cls / obj / str(meta.get("sequence") or "Sequence001") / \
        str(meta.get("view") or "Depth001")
    n = lambda p: ((np.asarray(p, np.float64) - c) / s)   # noqa: E731
    # each prediction under its source frame's name (a HOT import's own frame numbers, else the
    # camera frame + 1), so that a partial result lines up with the source's ground truth
    numbers = (np.asarray(session.f["hot"]["frame_number"][:], np.int64)
               if "hot" in session.f and "frame_number" in session.f["hot"] else None)
    params = r.hand_params(refined)
    rows = world_params_to_hot(params["pose"], params["trans"])
    with cleaned_on_failure() as claim:
        claim(seq_dir)           # FileExistsError unless empty; removed again on any failure
        for i in range(r.frames):
            ci, gi = int(r.camera_index[i]), int(r.glove_index[i])
            pts = fr.points(ci)
            force = fr.forces(gi)
            h = r.hand(i, refined)
            v, f = r.object_mesh(i)
            pc = {"points": n(pts), "force": np.zeros((24, 48)) if force is None else force,
                  "pc_ply": np.asarray(ply, np.float32)}
            rw = rows[i].copy()
            # HOT's hand: world = R_fix @ model(rows 1-16) + row 0; our hand is model(pose) +
            # trans, which world_params_to_hot maps exactly (the wrist is the model's origin)
            points = {"mano": rw, "pc_hand": n(h.vertices)}
            if len(f):
                points.update(points_obj=n(v).astype(np.float32), faces=np.asarray(f, np.int32))
            number = int(numbers[ci]) if numbers is not None else ci + 1
            write_frame(seq_dir / f"Frame{number:03d}", pc, points)
            if progress:
                progress(1)
        name = f"{obj}-{seq_dir.parent.name}-{seq_dir.name}"
        # the source's split, so the lists agree; added to the lists already there
        add_to_split(seq_dir.parent.parent.parent, str(meta.get("split") or "test"), name)
    return seq_dir
