"""Versioned calibration files besides the glove calibration (which lives in
drivers/glove_convert.py): camera extrinsics and the glove <-> camera time offset.

Both are small JSON documents with a ``format`` name and a ``major.minor`` version; readers accept
any minor version of the major they know and ignore unknown keys. Every file is written
atomically (temporary file + rename): a failed calibration never leaves a partial file.
Formats: docs/calibration-format.md.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers.errors import CalibrationError
from drivers.fileio import atomic_write_text
from drivers.glove_convert import GloveCalibration, check_format_header

EXTRINSICS_FORMAT = "vitam-extrinsics"
EXTRINSICS_MAJOR = 1
TIME_OFFSET_FORMAT = "vitam-time-offset"
TIME_OFFSET_MAJOR = 1

__all__ = ["CalibrationError", "Extrinsics", "TimeOffset", "atomic_write_text", "load_any",
           "save_glove_calibration", "now_iso"]


def now_iso() -> str:
    """UTC now (ISO 8601, seconds) for a file's ``created``; ``SOURCE_DATE_EPOCH`` (the
    reproducible-builds convention: seconds since 1970) pins it, so that two runs of a
    calibration on the same input give byte-identical files."""
    pinned = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if pinned:
        try:
            t = _dt.datetime.fromtimestamp(int(pinned), _dt.timezone.utc)
        except (ValueError, OverflowError, OSError):
            raise CalibrationError(f"SOURCE_DATE_EPOCH={pinned!r} is not a time "
                                   "(seconds since 1970)") from None
        return t.isoformat(timespec="seconds")
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _read_json(path: str | Path, what: str) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise CalibrationError(f"cannot read {what} {path}: {e}") from None
    except json.JSONDecodeError as e:
        raise CalibrationError(f"{what} {path} is not valid JSON: {e}") from None


def _rigid(T) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise CalibrationError("extrinsics: T_world_camera must be a finite 4x4 matrix")
    R = T[:3, :3]
    if (np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or abs(np.linalg.det(R) - 1) > 1e-6
            or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-12):
        raise CalibrationError("extrinsics: T_world_camera is not a rigid transform")
    return T


@dataclass
class Extrinsics:
    """camera -> world transform. ``T_world_camera`` (4, 4): p_world = T @ [p_camera; 1], metres.

    Camera frame: x right, y down, z forward (drivers.camera). World frame: z up, the table plane
    at z = 0 (board methods: origin at the board's first inner corner; table-plane method: origin
    where the camera's optical axis meets the table). ``method`` is 'charuco', 'checkerboard' or
    'table-plane'; ``residual`` holds the fit quality (reprojection_px or plane_rms_m, counts).
    """

    T_world_camera: np.ndarray
    method: str
    residual: dict = field(default_factory=dict)
    intrinsics: dict | None = None
    board: dict | None = None
    camera: dict = field(default_factory=dict)
    source: str = ""
    created: str = field(default_factory=now_iso)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.T_world_camera = _rigid(self.T_world_camera)

    @property
    def T_camera_world(self) -> np.ndarray:
        T = self.T_world_camera
        inv = np.eye(4)
        inv[:3, :3] = T[:3, :3].T
        inv[:3, 3] = -T[:3, :3].T @ T[:3, 3]
        return inv

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points (m) -> world frame."""
        T = self.T_world_camera
        return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]

    def to_json(self) -> dict:
        return {"format": EXTRINSICS_FORMAT, "version": f"{EXTRINSICS_MAJOR}.0",
                "units": "m", "T_world_camera": self.T_world_camera.tolist(),
                "method": self.method, "residual": self.residual, "intrinsics": self.intrinsics,
                "board": self.board, "camera": self.camera, "source": self.source,
                "created": self.created, "meta": self.meta}

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=1) + "\n"

    @classmethod
    def from_json(cls, doc: dict) -> "Extrinsics":
        check_format_header(doc, EXTRINSICS_FORMAT, EXTRINSICS_MAJOR, "an extrinsics")
        try:
            return cls(np.asarray(doc["T_world_camera"], dtype=np.float64), str(doc["method"]),
                       dict(doc.get("residual") or {}), doc.get("intrinsics"), doc.get("board"),
                       dict(doc.get("camera") or {}), str(doc.get("source", "")),
                       str(doc.get("created", "")), dict(doc.get("meta") or {}))
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, CalibrationError):
                raise
            raise CalibrationError(f"malformed extrinsics file: {e}") from None

    @classmethod
    def load(cls, path: str | Path) -> "Extrinsics":
        return cls.from_json(_read_json(path, "extrinsics"))

    def save(self, path: str | Path) -> None:
        atomic_write_text(path, self.dumps())


@dataclass
class TimeOffset:
    """Glove <-> camera clock relation, estimated from press/tap events seen in both streams.

    Convention: a glove timestamp ``t_g`` (ns, host clock) corresponds to camera time
        t_c = t_g + offset_ns + drift_ppm * 1e-6 * (t_g - t_ref_ns)
    i.e. ``offset_ns`` is *added to glove timestamps* to put them on the camera timeline
    (positive when the glove's timestamps run early, e.g. a longer camera pipeline latency).
    """

    offset_ns: int
    drift_ppm: float = 0.0
    t_ref_ns: int = 0
    method: str = "xcorr"
    quality: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    source: str = ""
    created: str = field(default_factory=now_iso)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not np.isfinite(float(self.offset_ns)) or not np.isfinite(float(self.drift_ppm)):
            raise CalibrationError("time offset: offset and drift must be finite")
        self.offset_ns = int(self.offset_ns)
        self.drift_ppm = float(self.drift_ppm)
        self.t_ref_ns = int(self.t_ref_ns)

    def glove_to_camera(self, t_glove_ns) -> np.ndarray:
        """Glove timestamps (ns) -> camera timeline (ns, int64)."""
        t = np.asarray(t_glove_ns, dtype=np.int64)
        corr = self.offset_ns + np.rint(self.drift_ppm * 1e-6 * (t - self.t_ref_ns).astype(np.float64))
        return t + corr.astype(np.int64)

    def to_json(self) -> dict:
        return {"format": TIME_OFFSET_FORMAT, "version": f"{TIME_OFFSET_MAJOR}.0",
                "offset_ns": self.offset_ns, "drift_ppm": self.drift_ppm,
                "t_ref_ns": self.t_ref_ns,
                "convention": "t_camera = t_glove + offset_ns + drift_ppm*1e-6*(t_glove - t_ref_ns)",
                "method": self.method, "quality": self.quality, "events": self.events,
                "source": self.source, "created": self.created, "meta": self.meta}

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=1) + "\n"

    @classmethod
    def from_json(cls, doc: dict) -> "TimeOffset":
        check_format_header(doc, TIME_OFFSET_FORMAT, TIME_OFFSET_MAJOR, "a time-offset")
        try:
            return cls(int(doc["offset_ns"]), float(doc.get("drift_ppm", 0.0)),
                       int(doc.get("t_ref_ns", 0)), str(doc.get("method", "")),
                       dict(doc.get("quality") or {}), list(doc.get("events") or []),
                       str(doc.get("source", "")), str(doc.get("created", "")),
                       dict(doc.get("meta") or {}))
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, CalibrationError):
                raise
            raise CalibrationError(f"malformed time-offset file: {e}") from None

    @classmethod
    def load(cls, path: str | Path) -> "TimeOffset":
        return cls.from_json(_read_json(path, "time-offset"))

    def save(self, path: str | Path) -> None:
        atomic_write_text(path, self.dumps())


def save_glove_calibration(calib: GloveCalibration, path: str | Path) -> None:
    """Atomic save of a glove calibration (GloveCalibration.save is atomic too)."""
    calib.save(path)


def load_any(path: str | Path):
    """Load any calibration file by its ``format``: GloveCalibration, Extrinsics or TimeOffset
    (a block-table CSV loads as a GloveCalibration)."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        return GloveCalibration.load(p)
    doc = _read_json(p, "calibration")
    fmt = doc.get("format") if isinstance(doc, dict) else None
    if fmt == EXTRINSICS_FORMAT:
        return Extrinsics.from_json(doc)
    if fmt == TIME_OFFSET_FORMAT:
        return TimeOffset.from_json(doc)
    return GloveCalibration.from_json(doc)
