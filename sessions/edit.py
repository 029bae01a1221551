"""Edits of a finished session file: writes that happen after the recording, never during it.

Each refuses (SessionFormatError, one line; the file untouched) a ``.partial`` or unfinished
recording and a file another process holds open, and reads back what it wrote.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import h5py

from drivers.errors import first_line

from . import format as F
from .extrinsics import extrinsics_doc
from .reader import Session
from .validate import is_live
from .writer import fsync_path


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
        f = h5py.File(p, "r+", libver=F.LIBVER)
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
