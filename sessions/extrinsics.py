"""Camera extrinsics stored in a session (format 1.1): camera -> world transform + provenance.

The session keeps the whole ``vitam-extrinsics`` document (docs/calibration-format.md) verbatim
as the JSON root attribute ``extrinsics`` and who stored it as ``extrinsics_source``. Two ways in:

- at record time (``Recorder(..., extrinsics=...)``, ``capture record --extrinsics FILE``): the
  attributes are written when the file is created, before SWMR mode starts;
- afterwards (``set_extrinsics(path, ...)``, ``capture calibrate extrinsics ... --write S.h5``):
  only into a finished file that no other process holds open.

Frames: p_world = T_world_camera @ [p_camera, 1], metres; camera x right, y down, z forward;
world z up, table plane z = 0.

``calib.files`` (the Extrinsics class and its checks) is imported inside the functions:
calib imports sessions only lazily too (calib.time_sync), so neither import time has a cycle.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from drivers.errors import first_line

from . import format as F
from .writer import fsync_path


def extrinsics_doc(ext) -> dict:
    """A checked ``vitam-extrinsics`` document from an Extrinsics object, a dict or a file path.

    Raises ``CalibrationError`` (a ValueError, one line) for a foreign or malformed document
    (wrong format name or major version, T not a finite rigid 4x4 transform)."""
    from calib.files import Extrinsics

    if isinstance(ext, Extrinsics):
        return ext.to_json()
    if isinstance(ext, (str, Path)):
        return Extrinsics.load(ext).to_json()
    if isinstance(ext, dict):
        return Extrinsics.from_json(ext).to_json()
    raise TypeError(f"extrinsics must be an Extrinsics, a document dict or a path, not "
                    f"{type(ext).__name__}")


def read_extrinsics(attrs, path: str | Path = ""):
    """The ``calib.files.Extrinsics`` stored in a session's root attributes, or None (1.0 files,
    or none stored). A stored document that does not load is a SessionFormatError."""
    if F.A_EXTRINSICS not in attrs:
        return None
    doc = F.load_json_attr(attrs, F.A_EXTRINSICS)
    if not doc:
        return None
    from calib.files import Extrinsics
    from drivers.errors import CalibrationError

    try:
        return Extrinsics.from_json(doc)
    except CalibrationError as e:
        raise F.SessionFormatError(f"{path}: stored camera extrinsics are unusable: {e}") from None


def as_transform(ext) -> np.ndarray:
    """(4, 4) float64 T_world_camera from an Extrinsics (or anything with T_world_camera) or a
    4x4 array-like."""
    T = getattr(ext, "T_world_camera", ext)
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"a camera -> world transform is a 4x4 matrix, not {T.shape}")
    return T


def to_world(points: np.ndarray, T_world_camera) -> np.ndarray:
    """(N, 3) camera-frame points (m) -> (N, 3) float64 world-frame points (m)."""
    T = as_transform(T_world_camera)
    return np.asarray(points, dtype=np.float64).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]


def set_extrinsics(path: str | Path, extrinsics, source: str = "") -> dict:
    """Store camera extrinsics (an Extrinsics, a document dict or an extrinsics file path) in a
    finished session file; returns the stored document.

    Refuses (SessionFormatError, one line; the file is not touched) a missing or foreign file,
    a ``.partial`` or unfinished recording, and a file another process holds open (a recorder
    or a viewer: HDF5's own file lock would refuse too). The document is checked before the
    file is opened for writing. The write changes two root attributes and appends one ``note``
    event in a single short open; the attributes are read back and compared before returning.
    An earlier extrinsics is replaced (the note event says so).
    """
    import h5py

    from .reader import Session
    from .validate import is_live

    p = Path(path)
    doc = extrinsics_doc(extrinsics)      # a bad document fails before the session is opened
    if p.name.endswith(F.PARTIAL_SUFFIX):
        raise F.SessionFormatError(f"{p} is a recording in progress or interrupted (.partial): "
                                   f"wait for it to finish, or repair it first "
                                   f"('capture validate --repair')")
    with Session(p) as s:                 # format, version, not a directory, ...
        state = s.state
        had = s.f.attrs.get(F.A_EXTRINSICS) is not None
        has_camera = s.camera is not None
    if not has_camera:
        raise F.SessionFormatError(f"{p} has no camera stream: camera extrinsics do not apply")
    if state == "recording":
        raise F.SessionFormatError(f"{p} is still being recorded or was interrupted; "
                                   f"repair it first ('capture validate --repair')")
    if is_live(p):
        raise F.SessionFormatError(f"{p} is open in another process (a recorder or viewer); "
                                   f"close it first")
    text = json.dumps(doc, sort_keys=True)
    try:
        f = h5py.File(p, "r+", libver="latest")
    except OSError as e:
        msg = first_line(e)
        raise F.SessionFormatError(f"cannot open {p} for writing: {msg}") from None
    with f:
        f.attrs[F.A_EXTRINSICS] = text
        f.attrs[F.A_EXTRINSICS_SOURCE] = str(source)
        ev = f[F.EVENTS]
        n = ev.shape[0]
        ev.resize(n + 1, axis=0)
        detail = (f"extrinsics {'replaced' if had else 'stored'}: {doc.get('method')} "
                  f"({source or 'no source'})")
        ev[n] = (time.monotonic_ns(), b"note", detail.encode("utf-8", "replace")[:240])
    fsync_path(p)
    with Session(p) as s:                 # read back: what a reader will see
        back = s.f.attrs.get(F.A_EXTRINSICS)
        back = back.decode() if isinstance(back, bytes) else back
        if back != text:
            raise F.SessionFormatError(f"{p}: extrinsics read back differ from those written")
    return doc
