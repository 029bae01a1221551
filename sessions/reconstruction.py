"""Reconstruction result files ``S.recon.h5``: writer and lazy reader (docs/reconstruction-format.md).

One HDF5 file per reconstructed session, beside it (or in an output folder). The recording is
never touched: the result file carries the session's identity (path, size, creation time, a
hash of its streams) so it is never attached to another recording.

    from sessions.reconstruction import open_reconstruction
    with open_reconstruction("S.recon.h5") as r:
        r.frames, r.config, r.source, r.model, r.frame        # "world" | "camera" (metres)
        h = r.hand(0, refined=True)                           # HandFrame: pose, trans, shape, joints, vertices
        v, f = r.object_mesh(0)
        r.contact(0), r.taxel_positions(0), r.forces(0), r.diagnostics(0), r.diagnostics_table()

Crash safety follows the recorder (docs/session-format.md): the layout is created up front, the
file switches to HDF5 SWMR mode, frames are appended (payload first, ``camera_index`` last:
the commit marker) and flushed after every batch, so a killed process leaves every flushed frame
readable. ``ReconstructionWriter.resume`` continues such a file: it copies the complete frames
into a fresh file (a file whose SWMR writer died cannot be reopened for writing in place) and
atomically replaces the old one, then appends.

This module is in the sessions layer: it stores arrays, it never imports recon.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.errors import first_line

from . import format as F

FORMAT_NAME = "vitam-recon"
FORMAT_MAJOR = 1
FORMAT_MINOR = 1      # 1.1: `forces` in HOT units for every session (1.0: a recording's calibration units)
FORMAT_VERSION = f"{FORMAT_MAJOR}.{FORMAT_MINOR}"
SUFFIX = ".recon.h5"

STATE_WRITING = 0     # being written, interrupted, or cancelled: resumable
STATE_COMPLETE = 1    # every planned frame written and the summary filled

HAND_STAGES = ("net", "refined")
HAND_FIELDS = ("pose", "trans", "shape", "joints", "vertices")
ENERGIES = ("E", "B", "L_r", "L_o", "total")
DIAG_SCALARS = ENERGIES + ("pairs", "iterations", "net_ms", "refine_ms", "write_ms")
MARKER = "camera_index"
"""Written last for each frame: the frame count is the shortest per-frame dataset."""


@dataclass
class HandFrame:
    """One hand in one frame, metres in the result's frame (``Reconstruction.frame``).

    pose (48,) axis-angle, MANO order (global rotation, then index, middle, little, ring, thumb
    joints 1-3), relative to the flat hand; trans (3,) m; shape (10,) (zeros: the built-in
    hand's mean shape); joints (21, 3) m (16 joints then 5 tips, MANO order); vertices (V, 3) m.
    """

    pose: np.ndarray
    trans: np.ndarray
    shape: np.ndarray
    joints: np.ndarray
    vertices: np.ndarray


@dataclass
class FrameRecord:
    """What the writer stores for one frame (lengths in metres, the result's frame).

    ``forces``: (T,) per-taxel force in layout order (calibration units, N for a force
    calibration) or None for a session without a glove; ``energies``: E, B, L_r, L_o, total
    of the refinement (NaN where it did not run). The source indices and the skew come last,
    with "unset" defaults: the pipeline fills them when it places the frame in a session.
    """

    net: HandFrame
    refined: HandFrame
    object_vertices: np.ndarray
    object_faces: np.ndarray
    contact: np.ndarray
    taxels_net: np.ndarray
    taxels_refined: np.ndarray
    forces: np.ndarray | None
    energies: dict
    pairs: int
    iterations: int
    net_ms: float
    refine_ms: float
    camera_index: int = -1
    glove_index: int = -1
    skew_ms: float = float("nan")
    timestamp_s: float = float("nan")


def result_path(session_path: str | Path, out_dir: str | Path | None = None) -> Path:
    """``S.h5`` -> ``S.recon.h5`` beside the session, or in ``out_dir``."""
    p = Path(session_path)
    name = p.name
    for suf in (F.PARTIAL_SUFFIX, ".h5", ".hdf5"):
        if name.endswith(suf):
            name = name[: -len(suf)]
    name = name + SUFFIX
    return (Path(out_dir) if out_dir is not None else p.parent) / name


def find_result(session_path: str | Path, out_dir: str | Path | None = None) -> Path:
    """Where a session's result is looked for: in ``out_dir`` when one is there, else beside
    the session (the path returned need not exist)."""
    if out_dir:
        rp = result_path(session_path, out_dir)
        if rp.exists():
            return rp
    return result_path(session_path)


# ---- session identity -------------------------------------------------------------------------
def source_identity(session) -> dict:
    """The identity of an open ``sessions.reader.Session``: path, size, creation time, format
    version, frame counts and ``streams_hash`` (SHA-256 over the creation attributes, every
    frame's timestamps and sequence numbers, and the first and last frame of each stream:
    cheap on a 10 GB file, and two recordings never share it)."""
    h = hashlib.sha256()
    attrs = session.f.attrs
    for k in (F.A_CREATED, F.A_T0_UTC, F.A_T0_HOST, F.A_SOURCE):
        h.update(f"{k}={attrs.get(k)!r};".encode())
    counts = {}
    for name, st in (("glove", session.glove), ("camera", session.camera)):
        n = 0 if st is None else len(st)
        counts[name] = n
        h.update(f"{name}:{n};".encode())
        if not n:
            continue
        h.update(np.ascontiguousarray(st.t_host_ns, dtype=np.int64).tobytes())
        h.update(np.ascontiguousarray(st.seq, dtype=np.int64).tobytes())
        for i in sorted({0, n - 1}):
            if name == "glove":
                a = st.raw(i)
            else:
                a = st.depth(i) if st.kind == "depth" else st.points(i)
            h.update(np.ascontiguousarray(a).tobytes())
    path = Path(session.path).resolve()
    try:
        size = path.stat().st_size
    except OSError:
        size = -1
    return {"path": str(path), "size": int(size), "created_utc": str(session.attrs.get(F.A_CREATED, "")),
            "format_version": ".".join(map(str, session.version)), "frames": counts,
            "streams_hash": h.hexdigest()}


def identity_mismatch(stored: dict, current: dict, strict: bool = False) -> str | None:
    """Why a result's stored source identity does not match ``current`` (None: it matches).

    The recording is the same when the creation time and the streams hash agree; ``strict``
    also requires the same size (a session edited since, e.g. new extrinsics, makes an older
    result stale)."""
    if stored.get("streams_hash") != current.get("streams_hash") or \
            stored.get("created_utc") != current.get("created_utc"):
        return (f"it belongs to another recording ({stored.get('path', '?')}, created "
                f"{stored.get('created_utc', '?')})")
    if strict and stored.get("size") != current.get("size"):
        return (f"the session changed since it was reconstructed (size {stored.get('size')} -> "
                f"{current.get('size')} bytes)")
    return None


# ---- writer -----------------------------------------------------------------------------------
def _ts(dtype=np.int64, tail=(), chunk=256, compress=False) -> dict:
    kw = dict(shape=(0, *tail), maxshape=(None, *tail), dtype=dtype, chunks=(chunk, *tail))
    if compress:
        kw.update(compression="lzf", shuffle=True)
    return kw


class ReconstructionWriter:
    """Create (``create``) or continue (``resume``) a result file and append frames. One owner
    thread. ``frames``: complete frames in the file."""

    def __init__(self, f, path: Path, frames: int) -> None:
        self.f = f
        self.path = Path(path)
        self.frames = int(frames)
        self.n_taxels = int(f.attrs["n_taxels"])
        self.n_vertices = int(f.attrs["n_hand_vertices"])
        self.has_forces = bool(f.attrs["has_forces"])
        self._vtotal = int(f["object/vertices"].shape[0])
        self._ftotal = int(f["object/faces"].shape[0])
        self._closed = False

    # ---- creation ------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | Path, *, config: dict, model: dict, source: dict, frame: str,
               hand_faces: np.ndarray, n_hand_vertices: int, n_taxels: int, has_forces: bool,
               planned_frames: int, hand_model: str = "vitam-hand", overwrite: bool = False
               ) -> "ReconstructionWriter":
        """A new result file at ``path`` (FileExistsError unless ``overwrite``)."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} already exists (overwrite=True replaces it)")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        f = cls._new_file(tmp, config=config, model=model, source=source, frame=frame,
                          hand_faces=hand_faces, n_hand_vertices=n_hand_vertices,
                          n_taxels=n_taxels, has_forces=has_forces,
                          planned_frames=planned_frames, hand_model=hand_model)
        f.swmr_mode = True
        f.flush()
        os.replace(tmp, path)      # a half-made layout never carries the final name
        return cls(f, path, 0)

    @staticmethod
    def _new_file(path: Path, *, config, model, source, frame, hand_faces, n_hand_vertices,
                  n_taxels, has_forces, planned_frames, hand_model, created=None):
        import h5py

        if frame not in ("world", "camera"):
            raise ValueError(f"frame must be 'world' or 'camera', not {frame!r}")
        path.unlink(missing_ok=True)
        try:
            f = h5py.File(path, "w", libver=F.LIBVER)
        except OSError as e:
            raise OSError(f"cannot create {path}: {first_line(e)}") from None
        try:
            from .writer import utc_iso
            a = f.attrs
            a["format"] = FORMAT_NAME
            a["format_version"] = FORMAT_VERSION
            a["software_version"] = F.software_version()
            a["created_utc"] = created or utc_iso()
            a["config"] = F.json_attr(config)
            a["model"] = F.json_attr(model)
            a["source"] = F.json_attr(source)
            a["frame"] = frame
            a["units"] = "metres"
            a["hand_model"] = hand_model
            a["n_taxels"] = int(n_taxels)
            a["n_hand_vertices"] = int(n_hand_vertices)
            a["has_forces"] = bool(has_forces)
            a["planned_frames"] = int(planned_frames)
            f.create_dataset("state", data=np.array([STATE_WRITING], dtype=np.int8))
            f.create_dataset("summary", shape=(0,), maxshape=(None,), dtype=np.uint8, chunks=(4096,))
            f.create_dataset("hand_faces", data=np.asarray(hand_faces, dtype=np.int32).reshape(-1, 3))
            T, V = int(n_taxels), int(n_hand_vertices)
            f.create_dataset("glove_index", **_ts())
            f.create_dataset("skew_ms", **_ts(np.float64))
            f.create_dataset("timestamp_s", **_ts(np.float64))
            for st in HAND_STAGES:
                f.create_dataset(f"hand/{st}/pose", **_ts(np.float64, (48,)))
                f.create_dataset(f"hand/{st}/trans", **_ts(np.float64, (3,)))
                f.create_dataset(f"hand/{st}/shape", **_ts(np.float64, (10,)))
                f.create_dataset(f"hand/{st}/joints", **_ts(np.float64, (21, 3)))
                f.create_dataset(f"hand/{st}/vertices", **_ts(np.float32, (V, 3), 8, True))
                f.create_dataset(f"taxels/{st}", **_ts(np.float32, (T, 3), 8, True))
            f.create_dataset("object/vertices", **_ts(np.float32, (3,), 16384, True))
            f.create_dataset("object/vertices_end", **_ts())
            f.create_dataset("object/faces", **_ts(np.int32, (3,), 16384, True))
            f.create_dataset("object/faces_end", **_ts())
            f.create_dataset("contact", **_ts(np.bool_, (T,), 64))
            if has_forces:
                f.create_dataset("forces", **_ts(np.float32, (T,), 64, True))
            for k in DIAG_SCALARS:
                f.create_dataset(f"diag/{k}", **_ts(np.float64))
            f.create_dataset(MARKER, **_ts())
        except BaseException:
            f.close()
            path.unlink(missing_ok=True)
            raise
        return f

    @classmethod
    def resume(cls, path: str | Path) -> "ReconstructionWriter":
        """Continue an unfinished result file: its complete frames are copied into a fresh
        file that replaces it atomically (readers holding the old one keep reading it)."""
        path = Path(path)
        with open_reconstruction(path) as old:
            if old.status == "complete":
                raise ValueError(f"{path} is complete; nothing to resume")
            n = old.frames
            oa = old.f.attrs
            tmp = path.with_name(path.name + ".tmp")
            f = cls._new_file(tmp, config=old.config, model=old.model, source=old.source,
                              frame=old.frame, hand_faces=old.hand_faces,
                              n_hand_vertices=int(oa["n_hand_vertices"]),
                              n_taxels=int(oa["n_taxels"]), has_forces=bool(oa["has_forces"]),
                              planned_frames=int(oa.get("planned_frames", 0)),
                              hand_model=_s(oa.get("hand_model", "")),
                              created=_s(oa.get("created_utc", "")))
            try:
                ve = int(old.f["object/vertices_end"][n - 1]) if n else 0
                fe = int(old.f["object/faces_end"][n - 1]) if n else 0
                for name in _per_frame(f):
                    src = old.f[name]
                    k = ve if name == "object/vertices" else fe if name == "object/faces" else n
                    if k:
                        dst = f[name]
                        dst.resize(k, axis=0)
                        dst[:] = src[:k]
            except BaseException:
                f.close()
                tmp.unlink(missing_ok=True)
                raise
        f.swmr_mode = True
        f.flush()
        os.replace(tmp, path)
        return cls(f, path, n)

    # ---- appends ---------------------------------------------------------------------------
    def append(self, recs: list[FrameRecord]) -> list[float]:
        """Append frames in one batch per dataset (payload first, the commit marker last, then
        a flush); returns each frame's share of the write time in ms (``diag/write_ms``)."""
        if not recs:
            return []
        t0 = time.perf_counter()
        T, V, B = self.n_taxels, self.n_vertices, len(recs)
        for st in HAND_STAGES:
            hs = [getattr(r, st) for r in recs]
            self._app(f"hand/{st}/pose", [np.asarray(h.pose, np.float64).reshape(48) for h in hs])
            self._app(f"hand/{st}/trans", [np.asarray(h.trans, np.float64).reshape(3) for h in hs])
            self._app(f"hand/{st}/shape", [_shape10(h.shape) for h in hs])
            self._app(f"hand/{st}/joints", [np.asarray(h.joints, np.float64).reshape(21, 3) for h in hs])
            self._app(f"hand/{st}/vertices", [np.asarray(h.vertices, np.float32).reshape(V, 3)
                                              for h in hs])
        self._app("taxels/net", [np.asarray(r.taxels_net, np.float32).reshape(T, 3) for r in recs])
        self._app("taxels/refined", [np.asarray(r.taxels_refined, np.float32).reshape(T, 3)
                                     for r in recs])
        ov = [np.asarray(r.object_vertices, np.float32).reshape(-1, 3) for r in recs]
        of = [np.asarray(r.object_faces, np.int32).reshape(-1, 3) for r in recs]
        self._app_ragged("object/vertices", ov)
        self._app_ragged("object/faces", of)
        vend = self._vtotal + np.cumsum([len(a) for a in ov], dtype=np.int64)
        fend = self._ftotal + np.cumsum([len(a) for a in of], dtype=np.int64)
        self._app("object/vertices_end", vend)
        self._app("object/faces_end", fend)
        self._vtotal, self._ftotal = int(vend[-1]), int(fend[-1])
        self._app("contact", [np.asarray(r.contact, bool).reshape(T) for r in recs])
        if self.has_forces:
            self._app("forces", [np.full(T, np.nan, np.float32) if r.forces is None else
                                 np.asarray(r.forces, np.float32).reshape(T) for r in recs])
        self._app("glove_index", [int(r.glove_index) for r in recs])
        self._app("skew_ms", [float(r.skew_ms) for r in recs])
        self._app("timestamp_s", [float(r.timestamp_s) for r in recs])
        for k in ENERGIES:
            self._app(f"diag/{k}", [float(r.energies.get(k, np.nan)) for r in recs])
        self._app("diag/pairs", [float(r.pairs) for r in recs])
        self._app("diag/iterations", [float(r.iterations) for r in recs])
        self._app("diag/net_ms", [float(r.net_ms) for r in recs])
        self._app("diag/refine_ms", [float(r.refine_ms) for r in recs])
        ms = 1e3 * (time.perf_counter() - t0) / B
        self._app("diag/write_ms", [ms] * B)
        self._app(MARKER, [int(r.camera_index) for r in recs])       # commit marker last
        self.f.flush()
        self.frames += B
        return [ms] * B

    def _app(self, name: str, values) -> None:
        ds = self.f[name]
        v = np.asarray(values, dtype=ds.dtype)
        n = ds.shape[0]
        ds.resize(n + len(v), axis=0)
        ds[n:n + len(v)] = v

    def _app_ragged(self, name: str, parts: list[np.ndarray]) -> None:
        parts = [p for p in parts if len(p)]
        if parts:
            self._app(name, np.concatenate(parts))

    def stored_net_pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """The network's (pose (48,), trans (3,)) of written frame i (a resumed run continues
        the tracker's warm start from it)."""
        return self.f["hand/net/pose"][i], self.f["hand/net/trans"][i]

    # ---- end ---------------------------------------------------------------------------------
    def finish(self, summary: dict | None = None, complete: bool = True) -> Path:
        """Fill the summary, set the state (complete, or left resumable), close. Returns the path."""
        if self._closed:
            return self.path
        from .writer import fsync_path, utc_iso
        doc = dict(summary or {})
        doc.setdefault("finished_utc", utc_iso())
        doc.setdefault("frames", self.frames)
        data = np.frombuffer(F.json_attr(doc).encode("utf-8"), dtype=np.uint8)
        ds = self.f["summary"]
        ds.resize(len(data), axis=0)
        ds[:] = data
        self.f.flush()
        if complete:
            self.f["state"][0] = STATE_COMPLETE
        self.f.flush()
        self.f.close()
        self._closed = True
        fsync_path(self.path)
        return self.path

    def close(self) -> None:
        """Close without marking complete (resumable)."""
        if not self._closed:
            self._closed = True
            try:
                self.f.flush()
                self.f.close()
            except Exception:
                pass


def _shape10(shape) -> np.ndarray:
    a = np.asarray(shape, np.float64).reshape(-1)
    out = np.zeros(10)
    out[:min(10, len(a))] = a[:10]
    return out


def _per_frame(f) -> list[str]:
    names: list[str] = []

    def visit(name, obj):
        import h5py
        if isinstance(obj, h5py.Dataset) and obj.maxshape and obj.maxshape[0] is None \
                and name != "summary":
            names.append(name)
    f.visititems(visit)
    # the marker last, as in an append
    return sorted(names, key=lambda n: n == MARKER)


def _s(v) -> str:
    return v.decode() if isinstance(v, bytes) else ("" if v is None else str(v))


# ---- reader -----------------------------------------------------------------------------------
def _open_h5(path: Path):
    """Read-only: plain for finished files, SWMR for one being written or interrupted."""
    import h5py

    F.sniff(path, what="reconstruction file")
    try:
        return h5py.File(path, "r")
    except Exception as e:
        msg = first_line(e)
        if "already open for write" not in msg and "consistency flags" not in msg:
            raise F.SessionFormatError(f"{path} is damaged or truncated (HDF5 cannot open it: "
                                       f"{msg})") from None
    try:
        return h5py.File(path, "r", swmr=True, libver=F.LIBVER)
    except Exception as e:
        raise F.SessionFormatError(f"{path} is damaged (HDF5 cannot open it: {first_line(e)})") from None


class Reconstruction:
    """A result file opened read-only (lazy: frames are read on access). Context manager.
    ``refresh()`` sees frames appended since opening (a run in progress)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.f = _open_h5(self.path)
        try:
            fmt = _s(self.f.attrs.get("format"))
            if fmt != FORMAT_NAME:
                what = "a session file, not a reconstruction" if fmt == F.FORMAT_NAME else \
                    f"not a reconstruction (no 'format={FORMAT_NAME}' attribute)"
                raise F.SessionFormatError(f"{self.path} is {what}")
            ver = _s(self.f.attrs.get("format_version"))
            try:
                major = int(ver.partition(".")[0])
            except ValueError:
                raise F.SessionFormatError(f"{self.path}: bad reconstruction format version {ver!r}") from None
            if major != FORMAT_MAJOR:
                raise F.SessionFormatError(
                    f"{self.path}: reconstruction format {ver} is not supported (this software "
                    f"reads {FORMAT_MAJOR}.x)")
            self.version = ver
        except BaseException:
            self.f.close()
            raise
        self._n = None
        self._faces = None

    def close(self) -> None:
        try:
            self.f.close()
        except Exception:
            pass

    def __enter__(self) -> "Reconstruction":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def refresh(self) -> None:
        """See frames written since opening."""
        for name in _per_frame(self.f) + ["state", "summary"]:
            try:
                self.f[name].refresh()
            except Exception:
                pass
        self._n = None

    # ---- header -------------------------------------------------------------------------------
    @property
    def frames(self) -> int:
        """Complete frames: the shortest per-frame dataset (the marker is written last), and no
        frame whose mesh lies beyond the stored vertices/faces."""
        if self._n is None:
            f = self.f
            n = min(f[k].shape[0] for k in _per_frame(f)
                    if k not in ("object/vertices", "object/faces"))
            for end, data in (("object/vertices_end", "object/vertices"),
                              ("object/faces_end", "object/faces")):
                if n:
                    n = min(n, int(np.searchsorted(f[end][:n], f[data].shape[0], side="right")))
            self._n = n
        return self._n

    def __len__(self) -> int:
        return self.frames

    def _json(self, key: str) -> dict:
        return F.load_json_attr(self.f.attrs, key, {}) or {}

    @property
    def config(self) -> dict:
        """The run's ReconstructConfig.to_dict()."""
        return self._json("config")

    @property
    def source(self) -> dict:
        """The session's identity (``source_identity``)."""
        return self._json("source")

    @property
    def model(self) -> dict:
        """The checkpoint: path, sha256, net config, meta."""
        return self._json("model")

    @property
    def frame(self) -> str:
        """'world' or 'camera': the frame every length is in (metres)."""
        return _s(self.f.attrs.get("frame", "camera"))

    @property
    def software_version(self) -> str:
        return _s(self.f.attrs.get("software_version"))

    @property
    def planned_frames(self) -> int:
        return int(self.f.attrs.get("planned_frames", 0))

    @property
    def status(self) -> str:
        """'complete' (every planned frame written) or 'partial' (running, interrupted,
        cancelled: ``capture reconstruct --resume`` continues it)."""
        try:
            self.f["state"].refresh()
        except Exception:
            pass
        return "complete" if int(self.f["state"][0]) == STATE_COMPLETE else "partial"

    @property
    def summary(self) -> dict:
        ds = self.f["summary"]
        if not ds.shape[0]:
            return {}
        try:
            return json.loads(bytes(ds[:]).decode("utf-8", "replace"))
        except ValueError:
            return {}

    @property
    def has_forces(self) -> bool:
        return bool(self.f.attrs.get("has_forces", False))

    def check_source(self, session_path: str | Path, strict: bool = False) -> None:
        """SessionFormatError unless this result belongs to the session at ``session_path``."""
        from .reader import Session
        with Session(session_path) as s:
            why = identity_mismatch(self.source, source_identity(s), strict)
        if why:
            raise F.SessionFormatError(f"{self.path} does not belong to {session_path}: {why}")

    # ---- per-frame arrays -------------------------------------------------------------------
    def _i(self, i: int) -> int:
        n = self.frames
        j = int(i)
        i = j + n if j < 0 else j
        if not 0 <= i < n:
            raise IndexError(f"reconstructed frame {j} out of range (0..{n - 1})")
        return i

    def _col(self, name: str) -> np.ndarray:
        return self.f[name][: self.frames]

    @property
    def camera_index(self) -> np.ndarray:
        """(n,) int: the session's camera frame of each result frame."""
        return self._col(MARKER)

    @property
    def glove_index(self) -> np.ndarray:
        """(n,) int: the glove frame paired with it (-1: no glove)."""
        return self._col("glove_index")

    @property
    def skew_ms(self) -> np.ndarray:
        """(n,) glove time - camera time of each pair, ms (NaN without a glove)."""
        return self._col("skew_ms")

    @property
    def timestamps(self) -> np.ndarray:
        """(n,) s: the camera frame's host time relative to the session's first camera frame."""
        return self._col("timestamp_s")

    @property
    def hand_faces(self) -> np.ndarray:
        """(F, 3) int: triangles of the hand model's skin (the stored vertices' topology)."""
        if self._faces is None:
            self._faces = self.f["hand_faces"][:].astype(np.int64)
        return self._faces

    def hand(self, i: int, refined: bool = True) -> HandFrame:
        """Frame i's hand after (``refined``) or before refinement (the network's)."""
        i = self._i(i)
        g = self.f[f"hand/{'refined' if refined else 'net'}"]
        return HandFrame(*(g[k][i] for k in HAND_FIELDS))

    def hand_params(self, refined: bool = True) -> dict[str, np.ndarray]:
        """Every frame's pose (n, 48), trans (n, 3), shape (n, 10), joints (n, 21, 3)."""
        g = self.f[f"hand/{'refined' if refined else 'net'}"]
        n = self.frames
        return {k: g[k][:n] for k in ("pose", "trans", "shape", "joints")}

    def object_mesh(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (V, 3) float32 m, faces (F, 3) int32) of frame i's object (may be empty)."""
        i = self._i(i)
        out = []
        for name in ("vertices", "faces"):
            ends = self.f[f"object/{name}_end"]
            a = int(ends[i - 1]) if i else 0
            out.append(self.f[f"object/{name}"][a:int(ends[i])])
        return out[0], out[1]

    def contact(self, i: int) -> np.ndarray:
        """(T,) bool per glove taxel (layout order)."""
        return self.f["contact"][self._i(i)].astype(bool)

    def taxel_positions(self, i: int, refined: bool = True) -> np.ndarray:
        """(T, 3) m: the taxels placed on that frame's hand (layout order)."""
        return self.f[f"taxels/{'refined' if refined else 'net'}"][self._i(i)]

    def forces(self, i: int) -> np.ndarray | None:
        """(T,) per-taxel force (calibration units) used for frame i, or None without a glove."""
        if not self.has_forces:
            return None
        return self.f["forces"][self._i(i)]

    def diagnostics(self, i: int) -> dict:
        """{"energies": {E, B, L_r, L_o, total}, "pairs", "iterations", "net_ms", "refine_ms",
        "write_ms"} of frame i."""
        i = self._i(i)
        d = {k: float(self.f[f"diag/{k}"][i]) for k in DIAG_SCALARS}
        out = {"energies": {k: d[k] for k in ENERGIES}}
        out.update(pairs=int(d["pairs"]), iterations=int(d["iterations"]), net_ms=d["net_ms"],
                   refine_ms=d["refine_ms"], write_ms=d["write_ms"])
        return out

    def diagnostics_table(self) -> dict[str, np.ndarray]:
        """Per-frame arrays (n,) of every diagnostic scalar, plus skew_ms and timestamps."""
        out = {k: self._col(f"diag/{k}") for k in DIAG_SCALARS}
        out["skew_ms"] = self.skew_ms
        out["timestamp_s"] = self.timestamps
        return out


def open_reconstruction(path: str | Path) -> Reconstruction:
    """Open a result file read-only (SessionFormatError, one line, for anything else)."""
    return Reconstruction(path)
