"""Camera extrinsics stored in a session (format 1.1): camera -> world transform + provenance.

The session keeps the whole ``vitam-extrinsics`` document (docs/calibration-format.md) verbatim
as the JSON root attribute ``extrinsics`` and who stored it as ``extrinsics_source``. Two ways in:

- at record time (``Recorder(..., extrinsics=...)``, ``capture record --extrinsics FILE``): the
  attributes are written when the file is created, before SWMR mode starts;
- afterwards (``sessions.edit.set_extrinsics(path, ...)``, ``capture calibrate extrinsics ... --write S.h5``):
  only into a finished file that no other process holds open.

Frames: p_world = T_world_camera @ [p_camera, 1], metres; camera x right, y down, z forward;
world z up, table plane z = 0.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from calib.files import Extrinsics
from drivers.errors import CalibrationError

from . import format as F


def extrinsics_doc(ext) -> dict:
    """A checked ``vitam-extrinsics`` document from an Extrinsics object, a dict or a file path.

    Raises ``CalibrationError`` (a ValueError, one line) for a foreign or malformed document
    (wrong format name or major version, T not a finite rigid 4x4 transform)."""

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
