"""Small file helpers shared by every layer: atomic writes and well-known file signatures.

Atomic writes go to a temporary file in the target's directory, are flushed to disk and then
renamed over the target, so a reader sees either the old file or the complete new one, never a
partial one. The new file gets the permissions a plain ``open(path, "w")`` would give it: an
existing target keeps its mode, a new one gets 0o666 minus the process umask (``mkstemp``
alone would leave it 0o600, unreadable to the other users of a shared calibration folder).

``known_format`` names a file from its first bytes, so that commands can say "x.npz is a zip
archive, not a session file" instead of a library's traceback.
"""
from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
"""The 8-byte signature every HDF5 file (every session file) starts with."""

HDF5_FILE = "an HDF5 file"
ZIP_FILE = "a zip archive (.npz?)"

KNOWN_FORMATS: tuple[tuple[bytes, str], ...] = (
    (HDF5_MAGIC, HDF5_FILE),
    (b"\x93NUMPY", "a NumPy .npy array"),
    (b"PK\x03\x04", ZIP_FILE),
    (b"\x89PNG", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"\x1f\x8b", "a gzip archive"),
    (b"\x7fELF", "an executable"),
    (b"%PDF", "a PDF document"),
)
"""(signature, what the file is) of formats users hand to the wrong command."""

SNIFF_BYTES = max(len(m) for m, _ in KNOWN_FORMATS)
"""How many leading bytes ``known_format`` needs."""


def known_format(head: bytes) -> str | None:
    """What a file starting with ``head`` is ("a PNG image", ...), or None if not known."""
    for magic, what in KNOWN_FORMATS:
        if head.startswith(magic):
            return what
    return None


def file_format(path: str | Path) -> str | None:
    """``known_format`` of the file at ``path`` (its first bytes), or None when the format is
    not known or the file cannot be read."""
    try:
        with open(path, "rb") as f:
            return known_format(f.read(SNIFF_BYTES))
    except OSError:
        return None


def _umask() -> int:
    """The process umask. Linux reports it in /proc (thread-safe); elsewhere it can only be
    read by setting it, briefly."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def _new_file_mode(path: Path) -> int:
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except OSError:
        return 0o666 & ~_umask()


def replace_refusal(path: str | Path, inputs=()) -> str | None:
    """Why writing a file at ``path`` would destroy data, or None when it would not: ``path`` is
    one of ``inputs`` (the files the command reads), or an existing HDF5 file (a recording or a
    reconstruction: nothing is written over one of those by a plain file write). Any other
    existing file may be replaced (re-running a calibration rewrites its file)."""
    p = Path(path)
    if not p.is_file():
        return None
    for q in inputs:
        if isinstance(q, (str, os.PathLike)) and Path(q).exists():
            try:
                if os.path.samefile(p, q):
                    return f"{p} is also an input of this command; write the output elsewhere"
            except OSError:
                pass
    if file_format(p) == HDF5_FILE:
        return (f"{p} is an existing HDF5 file (a recording or a reconstruction); refusing to "
                f"write over it: choose another file name")
    return None


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """Write ``path`` atomically: ``write(f)`` fills a binary temporary file in the same
    directory, which then replaces ``path``. On any failure the target is untouched and the
    temporary file removed; the exception propagates. An existing HDF5 file at ``path`` (a
    recording or a result) is never replaced: FileExistsError (``replace_refusal``)."""
    p = Path(path)
    why = replace_refusal(p)
    if why:
        raise FileExistsError(why)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent or ".")
    try:
        os.chmod(tmp, _new_file_mode(p))
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """``atomic_write`` of a bytes object."""
    atomic_write(path, lambda f: f.write(data))


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> None:
    """``atomic_write`` of a string (``encoding``, default UTF-8)."""
    def write(f: BinaryIO) -> None:
        if not isinstance(text, str):
            raise TypeError(f"text must be str, got {type(text).__name__}")
        f.write(text.encode(encoding))

    atomic_write(path, write)
