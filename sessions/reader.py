"""Session: lazy reader of a session file (finished, live or interrupted).

Nothing large is loaded at open: frames are read on access (``session.glove.raw(i)``,
``session.camera.depth(i)``); only per-frame timestamps (8 bytes a frame) are cached.

Time alignment. Both streams carry host times on one clock (time.monotonic_ns()). A stored
time offset maps glove time to camera time::

    camera_time = glove_time + time_offset_ns + drift_ppm * 1e-6 * (glove_time - glove_t0)

(``glove_t0`` = first glove timestamp). ``pairs()`` yields, for each camera frame, the glove
frame nearest in mapped time, with ``skew_ns = mapped_glove_time - camera_time`` (positive:
the glove frame is later than the camera frame), skipping pairs beyond ``max_skew_ms``.
``set_time_offset()`` stores the offset (the sync calibration writes it).

World frame (format 1.1): ``session.extrinsics`` is the stored camera -> world calibration
(sessions/extrinsics.py); ``session.camera.points_world(i)`` gives frame i's points in it.
Glove forces are drift-corrected on read when the stored calibration enables drift tracking
(``GloveStream.force(drift=...)``, sessions/glove_drift.py).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from calib.drift import DriftConfig
from drivers.camera import DepthFrame, Intrinsics, PointFrame
from drivers.errors import first_line
from drivers.glove import GloveFrame
from drivers.glove_convert import GloveCalibration, default_calibration
from drivers.pointcloud import depth_to_points

from . import format as F
from .extrinsics import read_extrinsics, to_world
from .glove_drift import DriftedForce


@dataclass(frozen=True)
class Event:
    t_ns: int
    kind: str
    detail: str


@dataclass(frozen=True)
class Pair:
    """One synchronised pair <P_t, M_t>: camera frame ``camera_index`` and glove frame
    ``glove_index``, skew_ns = mapped glove time - camera time."""

    camera_index: int
    glove_index: int
    skew_ns: int
    camera: object     # DepthFrame | PointFrame
    glove: object      # GloveFrame


def _open_h5(path: Path):
    """Open read-only: SWMR (works on live and interrupted files), else plain."""
    import h5py

    F.sniff(path)
    # A plain open first: it works for finished files and checks truncation. A file still being
    # written (or whose writer died) in SWMR mode refuses plain opens ("already open for write");
    # only those are opened as SWMR readers, and only when not shorter than the end address the
    # superblock records (an SWMR reader retries unreadable metadata for a long time).
    try:
        return h5py.File(path, "r")
    except Exception as e:   # h5py raises OSError, sometimes others, for junk files
        msg = first_line(e)
        if "already open for write" not in msg and "consistency flags" not in msg:
            raise F.SessionFormatError(f"{path} is damaged or truncated (HDF5 cannot open it: "
                                       f"{msg})") from None
    try:
        f = h5py.File(path, "r", swmr=True, libver=F.LIBVER)
    except Exception as e:
        msg = first_line(e)
        raise F.SessionFormatError(f"{path} is damaged (HDF5 cannot open it: {msg})") from None
    try:
        stored, actual = f.id.get_filesize(), os.path.getsize(path)
    except Exception:
        stored, actual = 0, 0
    if actual < stored:
        f.close()
        raise F.SessionFormatError(f"{path} is truncated ({actual} of {stored} bytes); copy the "
                                   f"whole file again")
    return f


class GloveStream:
    """The glove part of a session. Indices are frame numbers 0..len-1."""

    def __init__(self, session: "Session") -> None:
        self._s = session
        self._t = None
        self._calib = None
        self._drift_cache = None

    @property
    def _f(self):
        return self._s.f

    def __len__(self) -> int:
        return self._s._counts()["glove"]

    @property
    def has_force(self) -> bool:
        return F.G_FORCE in self._f

    def raw(self, index=slice(None)) -> np.ndarray:
        """Raw counts, (24, 48) uint16 for an int, (k, 24, 48) for a slice/array."""
        return _read(self._f[F.G_RAW], index, len(self))

    @property
    def t_host_ns(self) -> np.ndarray:
        if self._t is None or len(self._t) != len(self):
            self._t = self._f[F.G_T][: len(self)]
        return self._t

    @property
    def seq(self) -> np.ndarray:
        return self._f[F.G_SEQ][: len(self)]

    @property
    def t_receive_ns(self) -> np.ndarray | None:
        """Raw host receive time of each frame's last byte (format 1.2; -1 where the driver gave
        none), beside ``t_host_ns`` (the stamp fitted against frame index); None when the file
        does not store it."""
        if F.G_TRECV not in self._f:
            return None
        return self._f[F.G_TRECV][: len(self)]

    @property
    def calibration(self):
        """The GloveCalibration stored in the file (the built-in default when absent)."""
        if self._calib is None:
            txt = self._f[F.GLOVE].attrs.get(F.G_CALIB)
            if isinstance(txt, bytes):
                txt = txt.decode()
            self._calib = GloveCalibration.loads(txt) if txt else default_calibration()
        return self._calib

    @property
    def drift(self):
        """The stored calibration's drift-tracker settings (calib.drift.DriftConfig), or None
        when drift tracking is off for this session (the default)."""
        if not self.calibration.drift:
            return None       # the common case: no calib import
        return DriftConfig.from_calibration(self.calibration)

    def force(self, index=slice(None), drift=None) -> np.ndarray:
        """Force (float64, calibration units), (24, 48) for an int, (k, 24, 48) otherwise.

        HOT imports: the imported force, exactly. Otherwise derived from the raw counts via the
        stored calibration, drift-corrected (calib.drift: per-region baseline tracked while the
        region is unloaded, replacing the tare) when ``drift`` says so:
        None (default) - when the stored calibration enables drift tracking (``self.drift``);
        False - never; True - always (the stored settings, else DriftConfig() defaults);
        a calib.drift.DriftConfig - with those settings.
        Drift-corrected values equal calib.drift.drift_corrected_force over the whole stream
        (times: seconds since the first glove frame); random access is served from checkpoints.
        """
        cfg = self._drift_config(drift)
        if self.has_force:
            if cfg is not None and drift is not None:
                raise ValueError("this session's glove force was imported as force (HOT), not "
                                 "derived from raw counts: drift correction does not apply")
            return _read(self._f[F.G_FORCE], index, len(self))
        if cfg is None:
            return self.calibration.force(self.raw(index))
        n = len(self)
        if isinstance(index, (int, np.integer)):
            return self._drifted(cfg).force(np.array([_check_index(index, n, "glove")]))[0]
        if isinstance(index, slice):
            return self._drifted(cfg).force(np.arange(*index.indices(n), dtype=np.int64))
        idx = np.asarray(index, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise IndexError(f"frame index out of range (0..{n - 1})")
        uniq, inv = np.unique(idx, return_inverse=True)
        return self._drifted(cfg).force(uniq)[inv]

    def _drift_config(self, drift):
        if drift is False:
            return None
        if drift is None:
            return None if self.has_force else self.drift
        if drift is True:
            return self.drift or DriftConfig()
        if isinstance(drift, DriftConfig):
            return drift if drift.enabled else None
        raise TypeError(f"drift must be None, True, False or a DriftConfig, not {type(drift).__name__}")

    def _drifted(self, cfg):
        """The checkpointed drift-corrected force for ``cfg`` (one cached per settings)."""
        key = tuple(sorted(cfg.to_dict().items()))
        if self._drift_cache is None or self._drift_cache[0] != key:
            self._drift_cache = (key, DriftedForce(self, cfg))
        return self._drift_cache[1]

    def frame(self, i: int):
        i = _check_index(i, len(self), "glove")
        return GloveFrame(self.raw(i), int(self._f[F.G_T][i]), int(self._f[F.G_SEQ][i]))

    def __getitem__(self, i: int):
        return self.frame(i)

    def __iter__(self):
        n = len(self)
        for start in range(0, n, 256):
            raws = self.raw(slice(start, min(n, start + 256)))
            ts = self._f[F.G_T][start:start + len(raws)]
            sq = self._f[F.G_SEQ][start:start + len(raws)]
            for r, t, s in zip(raws, ts, sq):
                yield GloveFrame(r, int(t), int(s))


class CameraStream:
    """The camera part: depth images (kind 'depth') or ragged point clouds (kind 'points')."""

    def __init__(self, session: "Session") -> None:
        self._s = session
        self._t = None

    @property
    def _f(self):
        return self._s.f

    @property
    def kind(self) -> str:
        k = self._f[F.CAMERA].attrs.get(F.C_KIND, "")
        return k.decode() if isinstance(k, bytes) else str(k)

    def __len__(self) -> int:
        return self._s._counts()["camera"]

    @property
    def intrinsics(self):
        d = F.load_json_attr(self._f[F.CAMERA].attrs, F.C_INTRINSICS)
        return Intrinsics(**d) if d else None

    @property
    def shape(self) -> tuple[int, int] | None:
        return tuple(self._f[F.C_DEPTH].shape[1:]) if self.kind == "depth" else None

    @property
    def t_host_ns(self) -> np.ndarray:
        if self._t is None or len(self._t) != len(self):
            self._t = self._f[F.C_T][: len(self)]
        return self._t

    @property
    def t_device_ns(self) -> np.ndarray:
        return self._f[F.C_TDEV][: len(self)]

    @property
    def seq(self) -> np.ndarray:
        return self._f[F.C_SEQ][: len(self)]

    # ---- colour (format 1.2) -------------------------------------------------------------------
    @property
    def has_color(self) -> bool:
        """True when colour frames were recorded (format 1.2)."""
        return F.C_COLOR_END in self._f

    @property
    def color_intrinsics(self):
        """Intrinsics of the colour images (their own, not the depth's), or None."""
        if not self.has_color:
            return None
        d = F.load_json_attr(self._f[F.CAMERA].attrs, F.C_COLOR_INTRINSICS)
        return Intrinsics(**d) if d else None

    @property
    def color_distortion(self) -> np.ndarray | None:
        """Distortion coefficients of the colour camera (OpenCV order), or None."""
        if not self.has_color:
            return None
        d = F.load_json_attr(self._f[F.CAMERA].attrs, F.C_COLOR_DISTORTION)
        return None if d is None else np.asarray(d, dtype=np.float64)

    @property
    def color_t_host_ns(self) -> np.ndarray | None:
        """Host time of each frame's colour image (-1: the frame has none); None without colour."""
        return self._f[F.C_COLOR_T][: len(self)] if self.has_color else None

    @property
    def color_t_device_ns(self) -> np.ndarray | None:
        return self._f[F.C_COLOR_TDEV][: len(self)] if self.has_color else None

    def color(self, i: int) -> np.ndarray | None:
        """Frame i's colour image, decoded: (H', W', 3) uint8 BGR; None when frame i has none.
        SessionFormatError when the session recorded no colour."""
        if not self.has_color:
            raise F.SessionFormatError(f"{self._s.path}: no colour frames recorded")
        i = _check_index(i, len(self), "camera")
        ends = self._f[F.C_COLOR_END]
        start = int(ends[i - 1]) if i > 0 else 0
        end = int(ends[i])
        if end <= start:
            return None
        import cv2

        buf = np.asarray(self._f[F.C_COLOR][start:end], dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if img is None:
            raise F.SessionFormatError(f"{self._s.path}: colour image of camera frame {i} "
                                       f"cannot be decoded")
        return img

    def depth(self, index=slice(None)) -> np.ndarray:
        if self.kind != "depth":
            raise F.SessionFormatError("this session's camera stream holds point clouds, not depth")
        return _read(self._f[F.C_DEPTH], index, len(self))

    def points(self, i: int) -> np.ndarray:
        """(N, 3) points of frame i (dtype as stored: float32 live, source dtype for imports)."""
        if self.kind != "points":
            raise F.SessionFormatError("this session's camera stream holds depth images, not points")
        i = _check_index(i, len(self), "camera")
        ends = self._f[F.C_POINTS_END]
        start = int(ends[i - 1]) if i > 0 else 0
        return self._f[F.C_POINTS][start:int(ends[i])]

    @property
    def points_frame(self) -> str:
        """Frame of stored point clouds: 'camera' (metres) or 'hot_normalised' (n.u.); depth
        images back-project to 'camera'."""
        if self.kind == "depth":
            return "camera"
        fr = self._f[F.CAMERA].attrs.get("points_frame", "camera")
        return fr.decode() if isinstance(fr, bytes) else str(fr)

    def points_camera(self, i: int) -> np.ndarray:
        """(N, 3) float32/float64 points of frame i in the camera frame, metres: the depth image
        back-projected through the stored intrinsics (pixels without depth dropped), or the
        stored cloud. A HOT-normalised cloud is refused (it is not in camera metres)."""
        if self.kind == "depth":
            intr = self.intrinsics
            if intr is None:
                raise F.SessionFormatError(f"{self._s.path}: depth stream without intrinsics")
            return depth_to_points(self.depth(i), intr)
        if self.points_frame != "camera":
            raise F.SessionFormatError(
                f"{self._s.path}: the point clouds are in the '{self.points_frame}' frame, not "
                f"camera metres: camera extrinsics do not apply")
        return self.points(i)

    def points_world(self, i: int, extrinsics=None) -> np.ndarray:
        """(N, 3) float64 points of frame i in the world (table) frame, metres:
        p_world = T_world_camera @ [p_camera, 1] with the session's stored extrinsics, or
        ``extrinsics`` (a calib.files.Extrinsics or a 4x4 T_world_camera) when given.
        SessionFormatError when the session stores none and none is given."""
        ext = extrinsics if extrinsics is not None else self._s.extrinsics
        if ext is None:
            raise F.SessionFormatError(
                f"{self._s.path} has no camera extrinsics: store them with 'capture calibrate "
                f"extrinsics ... --write {self._s.path}' (or pass extrinsics=)")
        return to_world(self.points_camera(i), ext)

    def frame(self, i: int):
        i = _check_index(i, len(self), "camera")
        th, td, sq = (int(self._f[k][i]) for k in (F.C_T, F.C_TDEV, F.C_SEQ))
        if self.kind == "depth":
            return DepthFrame(self.depth(i), self.intrinsics, th, td, sq)
        fr = self._f[F.CAMERA].attrs.get("points_frame", "camera")
        return PointFrame(self.points(i), th, td, sq, fr.decode() if isinstance(fr, bytes) else str(fr))

    def __getitem__(self, i: int):
        return self.frame(i)

    def __iter__(self):
        for i in range(len(self)):
            yield self.frame(i)


class Session:
    """A session file opened for reading. Use as a context manager.

    ``Session(path)`` refuses (SessionFormatError, one line) anything that is not a session of a
    supported major version. Works on live files (call ``refresh()`` to see new frames) and on
    interrupted ones (``state == 'recording'``), reading what was flushed.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.f = _open_h5(self.path)
        try:
            attrs = self.f.attrs
            fmt = attrs.get(F.A_FORMAT)
            if isinstance(fmt, bytes):
                fmt = fmt.decode()
            if fmt != F.FORMAT_NAME:
                raise F.SessionFormatError(f"{self.path} is an HDF5 file but not a ViTaM session "
                                           f"(no '{F.A_FORMAT}={F.FORMAT_NAME}' attribute)")
            self.version = F.check_version(attrs.get(F.A_VERSION), self.path)
            if F.STATE not in self.f or F.EVENTS not in self.f:
                raise F.SessionFormatError(f"{self.path}: session file lacks its state/event datasets")
        except BaseException:
            self.f.close()
            raise
        self.glove = GloveStream(self) if F.GLOVE in self.f else None
        self.camera = CameraStream(self) if F.CAMERA in self.f else None
        self._count_cache = None
        self._ext_cache = None

    # ---- lifecycle -----------------------------------------------------------------------------
    def close(self) -> None:
        try:
            self.f.close()
        except Exception:
            pass

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def refresh(self) -> None:
        """See frames appended since opening (live files written in SWMR mode)."""
        for name in _stream_datasets(self.f) + [F.EVENTS, F.STATE, F.SUMMARY]:
            try:
                self.f[name].refresh()
            except Exception:
                pass
        self._count_cache = None

    # ---- counts ----------------------------------------------------------------------------------
    def _counts(self) -> dict:
        """Frames per stream: the shortest per-frame dataset (t_host_ns is written last)."""
        if self._count_cache is None:
            self._count_cache = stream_counts(self.f)
        return self._count_cache

    # ---- metadata ----------------------------------------------------------------------------------
    @property
    def attrs(self) -> dict:
        return {k: (v.decode() if isinstance(v, bytes) else v) for k, v in self.f.attrs.items()}

    @property
    def metadata(self) -> dict:
        return F.load_json_attr(self.f.attrs, F.A_META, {})

    @property
    def devices(self) -> dict:
        """Device descriptions: as they were at the stop (``/summary``, 1.2) when the file is
        finished, else as written at the start."""
        return F.read_summary(self.f)["devices"]

    @property
    def config(self) -> dict:
        return F.load_json_attr(self.f.attrs, F.A_CONFIG, {})

    @property
    def final(self) -> dict:
        """The summary written at the stop (``/summary`` in 1.2, the root attribute before);
        {} while recording or after an interruption."""
        return F.read_summary(self.f)["final"]

    @property
    def state(self) -> str:
        v = int(self.f[F.STATE][0])
        return {F.STATE_RECORDING: "recording", F.STATE_CLOSED: "closed",
                F.STATE_REPAIRED: "repaired"}.get(v, f"unknown({v})")

    @property
    def time_offset_ns(self) -> int:
        return int(self.f.attrs.get(F.A_OFFSET, 0))

    @property
    def drift_ppm(self) -> float:
        return float(self.f.attrs.get(F.A_DRIFT, 0.0))

    @property
    def extrinsics(self):
        """The stored camera -> world calibration (calib.files.Extrinsics: ``T_world_camera``
        (4, 4), p_world = T @ [p_camera, 1], metres, plus method, residual, source, created), or
        None (format 1.0 files, or none stored). Where it came from: ``extrinsics_source``."""
        if self._ext_cache is None:     # fixed while open (set_extrinsics refuses open files)
            self._ext_cache = (read_extrinsics(self.f.attrs, self.path),)
        return self._ext_cache[0]

    @property
    def extrinsics_source(self) -> str:
        v = self.f.attrs.get(F.A_EXTRINSICS_SOURCE, "")
        return v.decode() if isinstance(v, bytes) else str(v)

    @property
    def events(self) -> list[Event]:
        arr = self.f[F.EVENTS][:]
        return [Event(int(e["t_ns"]), e["kind"].decode("utf-8", "replace"),
                      e["detail"].decode("utf-8", "replace")) for e in arr]

    # ---- ground truth (imported HOT sequences, docs/hot-format.md) -------------------------------
    @property
    def has_ground_truth(self) -> bool:
        """Whether the session holds an imported HOT sequence's extra arrays (``/hot``)."""
        return F.HOT in self.f

    def ground_truth(self, frame: int, keys=None) -> dict[str, np.ndarray]:
        """Imported HOT arrays of camera frame ``frame`` by key (``points_obj``, ``faces``,
        ``pc_hand``, ``mano``, ...; units and frame as in HOT: positions in normalised units),
        only ``keys`` when given; empty when the session holds none. A key present in both
        files comes from ``pointcloud.npz``."""
        if F.HOT not in self.f:
            return {}
        hot = self.f[F.HOT]
        want = None if keys is None else set(keys)
        out: dict[str, np.ndarray] = {}
        for name in F.HOT_FILES:
            if name not in hot:
                continue
            for key, g in hot[name].items():
                if key in out or (want is not None and key not in want):
                    continue
                v = F.hot_key_value(g, frame)
                if v is not None:
                    out[key] = v
        return out

    def ground_truth_meshes(self, frame: int) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
        """The ground-truth meshes of camera frame ``frame`` that the session holds:
        ``"object"``: (vertices (V, 3), faces (F, 3)) from ``points_obj`` + ``faces``;
        ``"hand"``: (vertices (Vh, 3), None) from ``pc_hand`` (HOT stores no hand faces: they
        are the hand model's, which the caller supplies). Normalised units in the HOT frame,
        the frame of the imported point clouds (``points_frame == "hot_normalised"``)."""
        gt = self.ground_truth(frame, ("points_obj", "faces", "pc_hand"))
        out: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
        if "points_obj" in gt and "faces" in gt:
            out["object"] = (gt["points_obj"], gt["faces"])
        if "pc_hand" in gt:
            out["hand"] = (gt["pc_hand"], None)
        return out

    # ---- synchronisation -------------------------------------------------------------------------
    def mapped_glove_times(self, offset_ns: int | None = None, drift_ppm: float | None = None) -> np.ndarray:
        """Glove host times mapped onto the camera clock (int64 ns)."""
        t = self.glove.t_host_ns.astype(np.int64)
        off = self.time_offset_ns if offset_ns is None else int(offset_ns)
        ppm = self.drift_ppm if drift_ppm is None else float(drift_ppm)
        if len(t) == 0:
            return t
        out = t + off
        if ppm:
            out = out + np.rint((t - t[0]) * (ppm * 1e-6)).astype(np.int64)
        return out

    def pair_indices(self, max_skew_ms: float | None = 50.0, offset_ns: int | None = None,
                     drift_ppm: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(camera_index, glove_index, skew_ns) arrays of the pairs within max_skew_ms
        (None: every camera frame is paired)."""
        empty = (np.zeros(0, np.int64),) * 3
        if self.glove is None or self.camera is None or not len(self.glove) or not len(self.camera):
            return empty
        g = self.mapped_glove_times(offset_ns, drift_ppm)
        order = np.argsort(g, kind="stable")   # monotonic already, but never trust a clock
        gs = g[order]
        c = self.camera.t_host_ns.astype(np.int64)
        pos = np.searchsorted(gs, c)
        lo = np.clip(pos - 1, 0, len(gs) - 1)
        hi = np.clip(pos, 0, len(gs) - 1)
        pick = np.where(np.abs(gs[hi] - c) < np.abs(gs[lo] - c), hi, lo)
        skew = gs[pick] - c
        cam = np.arange(len(c), dtype=np.int64)
        gi = order[pick].astype(np.int64)
        if max_skew_ms is not None:
            ok = np.abs(skew) <= max_skew_ms * 1e6
            cam, gi, skew = cam[ok], gi[ok], skew[ok]
        return cam, gi, skew.astype(np.int64)

    def pairs(self, max_skew_ms: float | None = 50.0, offset_ns: int | None = None,
              drift_ppm: float | None = None) -> Iterator[Pair]:
        """Synchronised pairs <P_t, M_t>, lazily read, in camera order."""
        cam, gi, skew = self.pair_indices(max_skew_ms, offset_ns, drift_ppm)
        for c, g, s in zip(cam.tolist(), gi.tolist(), skew.tolist()):
            yield Pair(c, g, s, self.camera.frame(c), self.glove.frame(g))

    # ---- summary -----------------------------------------------------------------------------------
    def summary(self) -> dict:
        """Streams, counts, duration, rates, drops, metadata (what `capture info` prints)."""
        out = {"path": str(self.path), "format_version": ".".join(map(str, self.version)),
               "state": self.state, "source": self.attrs.get(F.A_SOURCE, ""),
               "software_version": self.attrs.get(F.A_SOFTWARE, ""),
               "created_utc": self.attrs.get(F.A_CREATED, ""), "metadata": self.metadata,
               "devices": self.devices, "time_offset_ns": self.time_offset_ns,
               "drift_ppm": self.drift_ppm, "streams": {}}
        kinds: dict[str, int] = {}
        evs = self.events
        for e in evs:
            kinds[e.kind] = kinds.get(e.kind, 0) + 1
        out["events"] = kinds
        out["markers"] = [e.detail for e in evs if e.kind == "marker"]
        t_all = []
        final = self.final
        for name, st in (("glove", self.glove), ("camera", self.camera)):
            if st is None:
                continue
            n = len(st)
            t = st.t_host_ns
            d = {"frames": n}
            if name == "camera":
                d["kind"] = st.kind
                if st.kind == "depth":
                    d["shape"] = list(st.shape)
            if n >= 2:
                dur = (int(t[-1]) - int(t[0])) / 1e9
                d["duration_s"] = dur
                d["rate_hz"] = (n - 1) / dur if dur > 0 else None
            if n:
                t_all += [int(t[0]), int(t[-1])]
            seq = st.seq
            d["seq_gaps"] = int(np.sum(np.maximum(np.diff(seq) - 1, 0))) if n >= 2 else 0
            d["dropped"] = int(final.get("dropped", {}).get(name, d["seq_gaps"]))
            for key in ("lost", "not_recorded"):          # 1.2: per cause, unrecordable
                if name in final.get(key, {}):
                    d[key] = final[key][name]
            if name in final.get("decoder", {}):
                d["decoder"] = final["decoder"][name]
            if name in final.get("failed", {}):
                d["failed"] = final["failed"][name]
            if name == "camera" and st.has_color:
                d["color"] = {"frames": int(np.sum(st.color_t_host_ns >= 0)),
                              "codec": _attr_str(self.f[F.CAMERA].attrs.get(F.C_COLOR_CODEC))}
            if name == "glove" and st.t_receive_ns is not None:
                d["t_receive_ns"] = True
            out["streams"][name] = d
        if final:
            out["clean"] = bool(final.get("clean", False))
        out["duration_s"] = (max(t_all) - min(t_all)) / 1e9 if t_all else 0.0
        if self.glove is not None and self.camera is not None and len(self.camera):
            _, _, skew = self.pair_indices(None)
            if len(skew):
                out["skew_ms"] = {"median_abs": float(np.median(np.abs(skew))) / 1e6,
                                  "max_abs": float(np.max(np.abs(skew))) / 1e6}
        out["extrinsics"] = None
        if F.A_EXTRINSICS in self.f.attrs:
            try:
                ext = self.extrinsics
            except F.SessionFormatError as e:
                out["extrinsics"] = {"error": str(e)}
            else:
                if ext is not None:
                    out["extrinsics"] = {"T_world_camera": ext.T_world_camera.tolist(),
                                         "method": ext.method, "residual": ext.residual,
                                         "source": ext.source, "created": ext.created,
                                         "stored_by": self.extrinsics_source}
        try:
            out["file_bytes"] = self.path.stat().st_size
        except OSError:
            pass
        return out


GLOVE_FRAME_DATASETS = (F.G_RAW, F.G_T, F.G_SEQ, F.G_FORCE, F.G_TRECV)
CAMERA_FRAME_DATASETS = (F.C_DEPTH, F.C_POINTS_END, F.C_T, F.C_TDEV, F.C_SEQ, F.C_COLOR_END,
                         F.C_COLOR_T, F.C_COLOR_TDEV)
"""The per-frame datasets of each stream (one entry per frame): a stream's frame count is the
shortest of them."""


def _stream_datasets(f) -> list[str]:
    return [n for n in GLOVE_FRAME_DATASETS + CAMERA_FRAME_DATASETS + (F.C_POINTS, F.C_COLOR)
            if n in f]


def stream_counts(f) -> dict:
    """Frames per stream in an open h5py file: min length over the stream's per-frame
    datasets; for point clouds also no frame whose end offset lies beyond the stored points."""
    out = {"glove": 0, "camera": 0}
    if F.GLOVE in f:
        names = [n for n in GLOVE_FRAME_DATASETS if n in f]
        out["glove"] = min(f[n].shape[0] for n in names) if names else 0
    if F.CAMERA in f:
        names = [n for n in CAMERA_FRAME_DATASETS if n in f]
        n = min(f[k].shape[0] for k in names) if names else 0
        for end_name, data_name in ((F.C_POINTS_END, F.C_POINTS), (F.C_COLOR_END, F.C_COLOR)):
            if end_name in f and n:
                ends = f[end_name][:n]
                total = f[data_name].shape[0]
                n = min(n, int(np.searchsorted(ends, total, side="right")))
        out["camera"] = n
    return out


def _attr_str(v) -> str:
    return v.decode() if isinstance(v, bytes) else ("" if v is None else str(v))


def _check_index(i, n: int, what: str) -> int:
    i = int(i)
    if i < 0:
        i += n
    if not 0 <= i < n:
        raise IndexError(f"{what} frame {i} out of range (0..{n - 1})")
    return i


def _read(ds, index, n: int) -> np.ndarray:
    if isinstance(index, slice):
        return ds[slice(*index.indices(n))]
    if isinstance(index, (int, np.integer)):
        return ds[_check_index(index, n, "frame")]
    idx = np.asarray(index, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise IndexError(f"frame index out of range (0..{n - 1})")
    uniq, inv = np.unique(idx, return_inverse=True)
    return ds[uniq][inv]


def open_session(path: str | Path) -> Session:
    return Session(path)


def set_time_offset(path: str | Path, offset_ns: int, drift_ppm: float = 0.0,
                    source: str = "") -> None:
    """Store the glove->camera time offset (camera_time = glove_time + offset_ns + drift) in a
    finished session file. ``source`` says where it came from (e.g. 'calibrate sync')."""
    import h5py

    s = Session(path)   # validates format/version
    state = s.state
    s.close()
    if state == "recording":
        raise F.SessionFormatError(f"{path} is still being recorded or was interrupted; "
                                   f"repair it first ('capture validate --repair')")
    with h5py.File(path, "r+", libver=F.LIBVER) as f:
        f.attrs[F.A_OFFSET] = int(offset_ns)
        f.attrs[F.A_DRIFT] = float(drift_ppm)
        f.attrs[F.A_OFFSET_SOURCE] = str(source)
        n = f[F.EVENTS].shape[0]
        import time
        f[F.EVENTS].resize(n + 1, axis=0)
        f[F.EVENTS][n] = (time.monotonic_ns(), b"note",
                          json.dumps({"time_offset_ns": int(offset_ns), "drift_ppm": float(drift_ppm),
                                      "source": source}).encode()[:240])
