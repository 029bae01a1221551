"""HOT sequences <-> session files, and session depth -> Open3D's RGBD dataset layout.

Import (``import_hot``): one ``DepthNNN`` sequence becomes one session (source "hot-import"):
- P_t: ``pointcloud.npz/points`` -> ``/camera/points`` (ragged, dtype kept: float64 in HOT, n.u.,
  ``points_frame = "hot_normalised"``).
- M_t: ``pointcloud.npz/force`` is a float "normalised pressure", not ADC counts, so it is kept
  exactly as ``/glove/force`` (float64); ``/glove/raw`` holds the counts the inverse calibration
  gives (what a replayed glove would send). Readers' ``glove.force()`` return the stored force.
- every other array of ``pointcloud.npz`` and ``points.npz`` (ground truth: pc_ply, object mesh
  points_obj/faces, occupancy samples points/occupancies, MANO rows, pc_hand, wrist_rot, contact)
  -> ``/hot/<file>/<key>/``: ``data`` (blocks concatenated on axis 0, dtype kept),
  ``block_end`` (B,) end row of each block, ``frame_block`` (T,) block of each frame (-1: absent).
  A frame whose array equals the previous frame's reuses its block (pc_ply, faces are stored once).
- Timestamps: frame i at ``i / fps`` (HOT has none), the same for glove and camera (skew 0).
- None-valued keys (object arrays) are absent by definition and not stored; nothing is unpickled.

Export (``export_hot``) writes the same directory tree back (``ROOT/<class>/<object>/SequenceNNN/
DepthNNN/FrameNNN``) with every stored array bit-exact, and adds the sequence to its split list.
"""
from __future__ import annotations

import json
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import numpy as np

from drivers.glove_convert import default_calibration
from drivers.glove_spec import COLS, ROWS
from drivers.hot import (HotFormatError, HotSequence, find_sequences, format_split, read_split,
                         write_frame)
from drivers.pointcloud import depth_to_points

from . import format as F
from .reader import Session
from .writer import SessionWriter, WriterConfig



class _KeyStore:
    """Incremental writer of one ground-truth key (see module doc)."""

    def __init__(self, group, key: str, first: np.ndarray) -> None:
        a = np.asarray(first)
        self.scalar = a.ndim == 0
        a = a.reshape(1) if self.scalar else a
        self.tail = a.shape[1:]
        self.dtype = a.dtype
        g = group.create_group(key)
        g.attrs["scalar"] = self.scalar
        chunk_rows = max(1, min(65536, (1 << 20) // max(1, a.dtype.itemsize * int(np.prod(self.tail) or 1))))
        kw = {"compression": "gzip", "compression_opts": 4, "shuffle": True} if a.dtype.kind in "fiub" else {}
        self.data = g.create_dataset("data", shape=(0,) + self.tail, maxshape=(None,) + self.tail,
                                     dtype=a.dtype, chunks=(chunk_rows,) + self.tail, **kw)
        self.block_end = g.create_dataset("block_end", shape=(0,), maxshape=(None,), dtype=np.int64,
                                          chunks=(1024,))
        self.frame_block = g.create_dataset("frame_block", shape=(0,), maxshape=(None,),
                                            dtype=np.int64, chunks=(1024,))
        self.prev: np.ndarray | None = None
        self.rows = 0
        self.blocks = 0

    def add(self, value: np.ndarray | None, frame: int) -> None:
        n = self.frame_block.shape[0]
        if n < frame:   # frames before this key first appeared
            self.frame_block.resize(frame, axis=0)
            self.frame_block[n:frame] = -1
        if value is None:
            self._frame(-1)
            return
        a = np.asarray(value)
        a = a.reshape(1) if a.ndim == 0 else a
        if a.shape[1:] != self.tail or a.dtype != self.dtype:
            raise HotFormatError(f"frame {frame}: array {self.data.name} changes shape/dtype "
                                 f"({a.dtype}{a.shape} vs {self.dtype}(*, {self.tail}))")
        if self.prev is not None and self.prev.shape == a.shape and np.array_equal(self.prev, a):
            self._frame(self.blocks - 1)
            return
        SessionWriter._append(self.data, a)
        self.rows += len(a)
        SessionWriter._append(self.block_end, np.array([self.rows], np.int64))
        self.blocks += 1
        self.prev = a
        self._frame(self.blocks - 1)

    def _frame(self, block: int) -> None:
        SessionWriter._append(self.frame_block, np.array([block], np.int64))


def _split_of(seq_path: Path, name: str) -> str:
    class_dir = seq_path.parent.parent.parent
    for split in ("train", "val", "test"):
        p = class_dir / f"{split}.lst"
        try:
            if name in read_split(p):
                return split
        except OSError:
            continue
    return ""


def import_hot(seq_dir: str | Path, out: str | Path, fps: float = 30.0, calibration=None,
               progress: Callable[[int], None] | None = None) -> Path:
    """Import one HOT sequence (a DepthNNN directory) into a new session file ``out``."""
    if fps <= 0:
        raise ValueError("fps must be > 0")
    seq = HotSequence(seq_dir)
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} already exists (refusing to overwrite)")
    out.parent.mkdir(parents=True, exist_ok=True)
    calib = calibration or default_calibration()
    first = seq[0].pointcloud()
    if "points" not in first:
        raise HotFormatError(f"{seq[0].path}: pointcloud.npz has no points")
    p = seq.path.resolve()
    info = {"class_id": p.parent.parent.parent.name, "object": p.parent.parent.name,
            "sequence": p.parent.name, "view": p.name, "name": seq.name,
            "source": str(p), "fps": fps, "split": _split_of(p, seq.name)}
    meta = {"subject": "", "object": info["object"], "task": "hot-import",
            "notes": f"imported from {p}", "hot": info}
    tmp = F.partial_path(out)
    tmp.unlink(missing_ok=True)
    w = SessionWriter(tmp, glove=True, glove_force=True, camera_kind="points",
                      points_dtype=np.asarray(first["points"]).dtype, points_frame="hot_normalised",
                      attrs={F.A_SOURCE: "hot-import", F.A_META: F.json_attr(meta),
                             F.A_DEVICES: F.json_attr({"glove": {"kind": "glove", "replay": str(p)},
                                                       "camera": {"kind": "camera", "replay": str(p)}}),
                             F.A_T0_HOST: 0},
                      glove_attrs={F.G_CALIB: calib.dumps(),
                                   "force_unit": "HOT normalised pressure (kept exactly in force)"},
                      config=WriterConfig(swmr=False))
    try:
        hot = w.f.create_group(F.HOT)
        for k, v in info.items():
            hot.attrs[k] = v if not isinstance(v, float) else float(v)
        stores: dict[str, dict[str, _KeyStore]] = {name: {} for name in F.HOT_FILES}
        groups = {name: hot.create_group(name) for name in F.HOT_FILES}
        frame_numbers, has_points = [], []
        key_order = {name: [] for name in F.HOT_FILES}
        dt = int(round(1e9 / fps))
        for i, fr in enumerate(seq.frames):
            pc = first if i == 0 else fr.pointcloud()
            pts_npz = fr.points()
            has_points.append((fr.path / "points.npz").exists())
            if "points" not in pc:
                raise HotFormatError(f"{fr.path}: pointcloud.npz has no points")
            force = pc.get("force")
            if force is None:
                raise HotFormatError(f"{fr.path}: pointcloud.npz has no force")
            force = np.asarray(force, dtype=np.float64)
            if force.shape != (ROWS, COLS):
                raise HotFormatError(f"{fr.path}: force has shape {force.shape}, not "
                                     f"({ROWS}, {COLS})")
            t = i * dt
            w.append_glove(calib.raw_from_force(force)[None], [t], [i], force=force[None])
            w.append_points([pc["points"]], [t], [t], [fr.index])
            for name, arrays in (("pointcloud", pc), ("points", pts_npz)):
                skip = ("points", "force") if name == "pointcloud" else ()
                for k, v in arrays.items():
                    if k not in key_order[name]:     # the archive's own order, streams included
                        key_order[name].append(k)
                    if k in skip:
                        continue
                    if k not in stores[name]:
                        stores[name][k] = _KeyStore(groups[name], k, v)
                    stores[name][k].add(v, i)
                for k, st in stores[name].items():
                    if k not in arrays:
                        st.add(None, i)
            frame_numbers.append(fr.index)
            if progress:
                progress(1)
        n = len(seq)
        for name in F.HOT_FILES:
            for st in stores[name].values():
                if st.frame_block.shape[0] < n:
                    k = st.frame_block.shape[0]
                    st.frame_block.resize(n, axis=0)
                    st.frame_block[k:] = -1
        hot.create_dataset("frame_number", data=np.asarray(frame_numbers, np.int64))
        hot.create_dataset("has_points_npz", data=np.asarray(has_points, bool))
        hot.attrs["key_order"] = json.dumps(key_order)
        ply = first.get("pc_ply")
        if ply is not None and len(ply):
            c = np.asarray(ply, np.float64).mean(0)
            s = 2.0 * np.max(np.linalg.norm(np.asarray(ply, np.float64) - c, axis=1))
            hot.attrs["norm_centre_m"] = c
            hot.attrs["norm_scale_m"] = s    # p_n = (p_m - c) / s (docs/hot-format.md)
        w.add_events([(0, "imported", f"HOT sequence {seq.name}: {n} frames")])
        w.close(final={"frames": {"glove": n, "camera": n}, "dropped": {"glove": 0, "camera": 0},
                       "clean": True, "duration_s": (n - 1) / fps}, final_name=out)
    except BaseException:
        _close_quiet(w)
        tmp.unlink(missing_ok=True)
        raise
    return out


def _close_quiet(w) -> None:
    try:
        if not w._closed:
            w._closed = True
            w.f.close()
    except Exception:
        pass


def ground_truth(session: Session, frame: int) -> dict[str, np.ndarray]:
    """Imported HOT arrays of one frame of an open session, by key (``points_obj``, ``faces``,
    ``pc_hand``, ``mano``, ...; n.u. as in HOT); empty when the session holds none.
    (``Session.ground_truth``; meshes: ``Session.ground_truth_meshes``.)"""
    return session.ground_truth(frame)


def export_hot(session_path: str | Path, root: str | Path, max_skew_ms: float = 50.0,
               progress: Callable[[int], None] | None = None) -> Path:
    """Write a session as a HOT sequence under ``root``; returns the DepthNNN directory.

    Imported sessions come back bit-exact (same tree, same arrays). Live recordings become
    ``<root>/live/<object or session>/Sequence001/Depth001`` with, per synchronised pair,
    ``points`` (point clouds as stored, or depth back-projected to camera-frame metres) and the
    glove ``force``; they have no ground truth.
    """
    with cleaned_on_failure() as claim:
        return _export_hot(session_path, Path(root), max_skew_ms, progress, claim)


def _export_hot(session_path, root: Path, max_skew_ms: float, progress, claim) -> Path:
    with Session(session_path) as s:
        if s.camera is None or s.glove is None:
            raise F.SessionFormatError(f"{session_path}: export to HOT needs both a glove and a camera stream")
        f = s.f
        if F.HOT in f:
            hot = f[F.HOT]
            a = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in hot.attrs.items()}
            seq_dir = root / str(a["class_id"]) / str(a["object"]) / str(a["sequence"]) / str(a["view"])
            claim(seq_dir)
            numbers = hot["frame_number"][:]
            has_pts = hot["has_points_npz"][:]
            order = json.loads(a.get("key_order", "{}"))
            n = len(s.camera)
            for i in range(n):
                streams = {"points": s.camera.points(i), "force": s.glove.force(i)}
                extra = {name: {} for name in F.HOT_FILES}
                for name in F.HOT_FILES:
                    for k in order.get(name, list(hot[name].keys())):
                        v = streams.get(k) if name == "pointcloud" and k in streams else (
                            F.hot_key_value(hot[name][k], i) if k in hot[name] else None)
                        if v is not None:
                            extra[name][k] = v
                # files imported before the order included the streams: the streams first
                pc = {**{k: v for k, v in streams.items() if k not in extra["pointcloud"]},
                      **extra["pointcloud"]}
                write_frame(seq_dir / f"Frame{int(numbers[i]):03d}", pc,
                            extra["points"] if has_pts[i] else None, compressed=True)
                if progress:
                    progress(1)
            add_to_split(seq_dir.parent.parent.parent, str(a.get("split") or "test"), str(a["name"]))
            return seq_dir
        obj = (s.metadata.get("object") or s.path.stem).replace("-", "_").replace("/", "_")
        seq_dir = root / "live" / obj / "Sequence001" / "Depth001"
        claim(seq_dir)
        cam, gi, _ = s.pair_indices(max_skew_ms)
        if not len(cam):
            raise F.SessionFormatError(f"{session_path}: no camera frame has a glove frame within "
                                       f"{max_skew_ms:g} ms")
        K = s.camera.intrinsics if s.camera.kind == "depth" else None
        camera_frame = s.camera.points_frame == "camera"
        for j, (c, g) in enumerate(zip(cam.tolist(), gi.tolist())):
            pts = s.camera.points(c) if K is None else depth_to_points(s.camera.depth(c), K)
            write_frame(seq_dir / f"Frame{j + 1:03d}",
                        {"points": _valid_points(pts, camera_frame), "force": s.glove.force(g)},
                        compressed=True)
            if progress:
                progress(1)
        add_to_split(seq_dir.parent.parent.parent, "test", f"{obj}-Sequence001-Depth001")
        return seq_dir


def _valid_points(pts: np.ndarray, camera_frame: bool) -> np.ndarray:
    """(M, 3) float32: the rows of a live cloud that are points, as HOT's clouds hold only
    measured points. Non-finite rows are dropped and, in the camera frame (metres), rows with
    z <= 0 (no depth: a prepared cloud's zero padding). float32, not HOT's float64: camera-frame
    metres from 1 mm depth steps, which float32 resolves to < 0.2 um at 1.5 m; half the bytes."""
    p = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
    ok = np.isfinite(p).all(axis=1)
    if camera_frame:
        ok &= p[:, 2] > 0
    return p if ok.all() else p[ok]


@contextmanager
def cleaned_on_failure():
    """``claim(dir)``: check that ``dir`` is empty and create it; if the export then fails
    (a full disk, an interrupt), every claimed directory is removed again, so that a retry is
    not refused by the half-written tree."""
    claimed: list[Path] = []

    def claim(d: Path) -> None:
        _check_empty(d)
        claimed.append(d)
    try:
        yield claim
    except BaseException:
        for d in claimed:
            shutil.rmtree(d, ignore_errors=True)
        raise


def _check_empty(d: Path) -> None:
    if d.exists() and any(d.iterdir()):
        raise FileExistsError(f"{d} already exists and is not empty (refusing to overwrite)")
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"cannot create {d}: {e.strerror or e}") from None


def add_to_split(class_dir: Path, split: str, name: str) -> None:
    """Add ``name`` to ``class_dir/<split>.lst`` (creating the three lists if missing)."""
    for sp in ("train", "val", "test"):
        p = class_dir / f"{sp}.lst"
        if not p.exists():
            p.write_text("")
    p = class_dir / f"{split if split in ('train', 'val', 'test') else 'test'}.lst"
    # read and rewritten whole, so a list that ends with or without a newline (or with CRLF)
    # never glues the new name to its last one; written in the real sample's format
    names = read_split(p)
    if name not in names:
        names.append(name)
    p.write_text(format_split(names))


def export_open3d(session_path: str | Path, out_dir: str | Path,
                  progress: Callable[[int], None] | None = None) -> Path:
    """Depth session -> Open3D RGBD dataset layout:

    ``out/depth/000000.png`` (16-bit, mm), ``out/color/000000.jpg``, ``out/camera_intrinsic.json``
    (Open3D PinholeCameraIntrinsic JSON) and ``out/config.json`` for Open3D's reconstruction
    system (depth_scale 1000). The colour images are the recorded ones when the depth is
    pixel-for-pixel with them (recorded with ``align_to_color``: the same size and intrinsics),
    and ICP then uses colour; otherwise (no colour, or colour from another viewpoint, which
    Open3D's RGBD pairs cannot take) flat grey placeholders, and ICP is point-to-plane. A frame
    without its colour image gets the grey placeholder too.
    """
    with cleaned_on_failure() as claim:
        return _export_open3d(session_path, Path(out_dir), progress, claim)


def _export_open3d(session_path, out: Path, progress, claim) -> Path:
    import cv2

    with Session(session_path) as s:
        if s.camera is None or s.camera.kind != "depth" or not len(s.camera):
            raise F.SessionFormatError(f"{session_path} holds no depth images (Open3D export needs a "
                                       f"depth session)")
        K = s.camera.intrinsics
        for sub in ("depth", "color"):
            claim(out / sub)
        grey = np.full((K.height, K.width, 3), 128, np.uint8)
        colour = _registered_colour(s.camera)
        for i in range(len(s.camera)):
            d = np.ascontiguousarray(s.camera.depth(i))
            if not cv2.imwrite(str(out / "depth" / f"{i:06d}.png"), d):
                raise OSError(f"cannot write {out / 'depth'}")
            c = s.camera.color(i) if colour else None
            cv2.imwrite(str(out / "color" / f"{i:06d}.jpg"), grey if c is None else c)
            if progress:
                progress(1)
        intr = {"width": K.width, "height": K.height,
                "intrinsic_matrix": [K.fx, 0.0, 0.0, 0.0, K.fy, 0.0, K.cx, K.cy, 1.0]}
        (out / "camera_intrinsic.json").write_text(json.dumps(intr, indent=1) + "\n")
        cfg = {"name": s.path.stem, "path_dataset": str(out.resolve()),
               "path_intrinsic": str((out / "camera_intrinsic.json").resolve()),
               "depth_scale": 1000.0, "max_depth": 3.0, "voxel_size": 0.01,
               "max_depth_diff": 0.07, "preference_loop_closure_odometry": 0.1,
               "preference_loop_closure_registration": 5.0, "tsdf_cubic_size": 3.0,
               "icp_method": "color" if colour else "point_to_plane",
               "global_registration": "ransac",
               "python_multi_threading": True}
        (out / "config.json").write_text(json.dumps(cfg, indent=1) + "\n")
    return out


def _registered_colour(camera) -> bool:
    """Whether the recorded colour images are pixel-for-pixel with the depth (same size and
    intrinsics, as with the OAK's ``align_to_color``)."""
    if not camera.has_color or camera.color_intrinsics is None:
        return False
    a, b = camera.intrinsics, camera.color_intrinsics
    return ((a.width, a.height) == (b.width, b.height) and
            all(abs(getattr(a, k) - getattr(b, k)) <= 1e-3 for k in ("fx", "fy", "cx", "cy")))


def find_all(root: str | Path) -> list[Path]:
    """Every HOT sequence (DepthNNN directory) under ``root``."""
    return find_sequences(root)


def default_name(seq_dir: str | Path) -> str:
    """``<object>-<SequenceNNN>-<DepthNNN>``: the session file name for an imported sequence."""
    p = Path(seq_dir).resolve()
    return f"{p.parent.parent.name}-{p.parent.name}-{p.name}"


__all__ = ["import_hot", "export_hot", "export_open3d", "ground_truth", "find_all",
           "default_name"]
