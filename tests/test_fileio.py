"""drivers/fileio.py: atomic writes (no partial file, the permissions a plain write gives) and
the one table of well-known file signatures (session sniffing and glove-dump use it)."""
from __future__ import annotations

import os
import re
import stat

import numpy as np
import pytest

from drivers.fileio import (HDF5_MAGIC, KNOWN_FORMATS, atomic_write, atomic_write_bytes,
                            atomic_write_text, known_format)
from sessions.format import SessionFormatError, sniff


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def test_new_files_get_the_umask_permissions_and_existing_ones_keep_theirs(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "new.json", "{}")
        assert _mode(tmp_path / "new.json") == 0o640           # 0o666 & ~0o027, not 0o600
        with open(tmp_path / "plain.json", "w") as f:            # what a plain write gives
            f.write("{}")
        assert _mode(tmp_path / "new.json") == _mode(tmp_path / "plain.json")
    finally:
        os.umask(old)
    p = tmp_path / "private.json"
    p.write_text("a")
    os.chmod(p, 0o600)
    atomic_write_text(p, "b")
    assert p.read_text() == "b" and _mode(p) == 0o600          # a private file stays private
    os.chmod(p, 0o664)
    atomic_write_bytes(p, b"c")
    assert p.read_bytes() == b"c" and _mode(p) == 0o664


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    p = tmp_path / "steps.npz"
    atomic_write(p, lambda f: np.savez_compressed(f, a=np.arange(3)))
    assert np.array_equal(np.load(p)["a"], np.arange(3))        # binary writers work as is

    def fail(f):
        f.write(b"half")
        raise RuntimeError("disk gone")

    with pytest.raises(RuntimeError, match="disk gone"):
        atomic_write(p, fail)
    assert np.array_equal(np.load(p)["a"], np.arange(3))
    with pytest.raises(TypeError):
        atomic_write_text(p, 12345)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["steps.npz"]
    with pytest.raises(OSError):
        atomic_write_text(tmp_path / "missing" / "x.json", "text")
    atomic_write_text(tmp_path / "u.txt", "Kraft \u00b5N")
    assert (tmp_path / "u.txt").read_bytes() == "Kraft \u00b5N".encode("utf-8")


def test_one_signature_table_for_every_reader(tmp_path):
    assert known_format(HDF5_MAGIC + b"rest") == "an HDF5 file"
    assert known_format(b"\xff\xff\x00\x09") is None            # a glove frame's start
    assert len({m for m, _ in KNOWN_FORMATS}) == len(KNOWN_FORMATS)
    # the session sniffer names every known format except its own
    for magic, what in KNOWN_FORMATS:
        p = tmp_path / "f.h5"
        p.write_bytes(magic + bytes(16))
        if magic == HDF5_MAGIC:
            sniff(p)
            continue
        with pytest.raises(SessionFormatError, match=re.escape(f"is {what}, not a session file")):
            sniff(p)
    # glove-dump uses the same table, with a hint for sessions
    from capture.commands.glove_dump import foreign_format

    assert foreign_format(b"\x89PNG\r\n") == "a PNG image"
    assert foreign_format(HDF5_MAGIC).startswith("an HDF5 file (a session?")
    assert foreign_format(b"\xff\xff\x00\x09" + bytes(10)) is None
